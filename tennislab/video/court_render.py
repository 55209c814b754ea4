"""Synthetic broadcast-like frames of a court seen by a known camera, for testing calibration.

The court's painted lines are drawn as the ground-plane rectangles they are (true widths), over a
surround and a court surface of different colours, so detection meets the same perspective
thinning of far lines that real footage has.
"""

from __future__ import annotations

import cv2
import numpy as np

from tennislab.court import geometry as g
from tennislab.video.calibration import PinholeCamera

SUPERSAMPLE = 4  # sub-pixel accuracy of the drawn polygons (cv2 fixed-point shift)


def _fill_ground_polygon(image: np.ndarray, camera: PinholeCamera, xy: np.ndarray, colour) -> None:
    uv = camera.project(np.hstack([xy, np.zeros((len(xy), 1))]))
    if not np.isfinite(uv).all():
        return
    pts = np.round(uv * (1 << SUPERSAMPLE)).astype(np.int32)  # pixel (i, j) is centred on (i, j), as cv2 draws
    cv2.fillPoly(image, [pts], colour, lineType=cv2.LINE_AA, shift=SUPERSAMPLE)


def render_court(camera: PinholeCamera, image_size: tuple[int, int], surround=(60, 110, 150), surface=(40, 80, 120),
                 paint=(235, 235, 235), noise: float = 4.0, seed: int = 0) -> np.ndarray:
    """RGB uint8 frame (H, W, 3) of the court through `camera`, with mild sensor noise."""
    width, height = image_size
    image = np.empty((height, width, 3), np.uint8)
    image[:] = (25, 25, 30)  # what lies beyond the surround (stands)
    big = np.array([[-30.0, -40.0], [30.0, -40.0], [30.0, 40.0], [-30.0, 40.0]])
    _fill_ground_polygon(image, camera, big, surround)
    d, b = g.DOUBLES_HALF_WIDTH, g.BASELINE_Y
    _fill_ground_polygon(image, camera, np.array([[-d, -b], [d, -b], [d, b], [-d, b]]), surface)
    for line in g.court_lines():
        a, e = np.array(line.start), np.array(line.end)
        along = (e - a) / np.linalg.norm(e - a)
        side = np.array([-along[1], along[0]]) * line.width / 2
        _fill_ground_polygon(image, camera, np.array([a - side, e - side, e + side, a + side]), paint)
    if noise > 0:
        rng = np.random.default_rng(seed)
        image = np.clip(image + rng.normal(0.0, noise, image.shape), 0, 255).astype(np.uint8)
    return image
