"""ITF court geometry in the court frame.

Court frame: origin at the court centre on the ground, x across the court (to the right seen
from the near side, where the broadcast camera is), y along the court toward the far baseline,
z up, metres. The near player plays at y < 0. Dimensions are to the outer edges of the lines,
as the ITF rules measure them, so a ball whose centre lands on a line is in.
"""

from __future__ import annotations

import dataclasses

import numpy as np

BASELINE_Y = 11.885
SERVICE_LINE_Y = 6.40
SINGLES_HALF_WIDTH = 4.115
DOUBLES_HALF_WIDTH = 5.485
NET_POST_X = 6.40            # posts 0.914 m outside the doubles sidelines
NET_HEIGHT_POST = 1.07
NET_HEIGHT_CENTRE = 0.914
LINE_WIDTH = 0.05
BASELINE_WIDTH = 0.10        # the ITF allows baselines up to 10 cm
CENTRE_MARK_LENGTH = 0.10
RUNOFF_BEHIND = 6.40         # typical tour surround behind each baseline
RUNOFF_SIDE = 3.66


def net_height(x: np.ndarray | float) -> np.ndarray:
    """Height of the net cord at x: 0.914 m at the centre strap, 1.07 m at the posts.

    The cord's sag is modelled as a parabola between the posts; outside the posts there is no net
    (height 0).
    """
    x = np.asarray(x, dtype=float)
    u = np.clip(np.abs(x) / NET_POST_X, 0.0, 1.0)
    h = NET_HEIGHT_CENTRE + (NET_HEIGHT_POST - NET_HEIGHT_CENTRE) * u**2
    return np.where(np.abs(x) <= NET_POST_X, h, 0.0)


def in_singles(xy: np.ndarray, side: np.ndarray | int) -> np.ndarray:
    """Whether ground points xy (..., 2) are in the singles court half `side` (+1 far, -1 near)."""
    xy = np.asarray(xy, dtype=float)
    side = np.asarray(side)
    y_signed = xy[..., 1] * np.sign(side)
    return (np.abs(xy[..., 0]) <= SINGLES_HALF_WIDTH) & (y_signed > 0.0) & (y_signed <= BASELINE_Y)


def in_service_box(xy: np.ndarray, side: np.ndarray | int, box: np.ndarray | int) -> np.ndarray:
    """Whether xy lands in the service box on half `side` (+1 far, -1 near).

    `box` is +1 for the box on the positive-x side and -1 for the negative-x side (the deuce box
    of the far half is the one on its server's right, x < 0 seen from the near side).
    """
    xy = np.asarray(xy, dtype=float)
    y_signed = xy[..., 1] * np.sign(side)
    x_signed = xy[..., 0] * np.sign(box)
    return (x_signed >= 0.0) & (x_signed <= SINGLES_HALF_WIDTH) & (y_signed > 0.0) & (y_signed <= SERVICE_LINE_Y)


@dataclasses.dataclass(frozen=True)
class Line:
    """A painted line as a centre segment on the ground with its width."""

    name: str
    start: tuple[float, float]
    end: tuple[float, float]
    width: float


def court_lines() -> list[Line]:
    """Every painted line of a tennis court (singles and doubles), centre segments inset so that
    the outer edge of each line sits on the ITF dimension."""
    bw, lw = BASELINE_WIDTH, LINE_WIDTH
    xd, xs = DOUBLES_HALF_WIDTH - lw / 2, SINGLES_HALF_WIDTH - lw / 2
    yb, ys = BASELINE_Y - bw / 2, SERVICE_LINE_Y - lw / 2
    lines = []
    for side, tag in ((1, "far"), (-1, "near")):
        lines.append(Line(f"{tag}_baseline", (-DOUBLES_HALF_WIDTH, side * yb), (DOUBLES_HALF_WIDTH, side * yb), bw))
        lines.append(Line(f"{tag}_service_line", (-xs, side * ys), (xs, side * ys), lw))
        lines.append(Line(f"{tag}_centre_mark", (0.0, side * BASELINE_Y), (0.0, side * (BASELINE_Y - CENTRE_MARK_LENGTH)), lw))
    for sx, tag in ((-1, "left"), (1, "right")):
        lines.append(Line(f"{tag}_doubles_sideline", (sx * xd, -BASELINE_Y), (sx * xd, BASELINE_Y), lw))
        lines.append(Line(f"{tag}_singles_sideline", (sx * xs, -BASELINE_Y), (sx * xs, BASELINE_Y), lw))
    lines.append(Line("centre_service_line", (0.0, -SERVICE_LINE_Y), (0.0, SERVICE_LINE_Y), lw))
    return lines


# The 14 court keypoints in the order used by common court-keypoint datasets ("far" = top of the
# broadcast image = +y, "left" = -x): outer line corners and service-line intersections, z = 0.
KEYPOINT_NAMES = (
    "doubles_far_left", "doubles_far_right", "doubles_near_left", "doubles_near_right",
    "singles_far_left", "singles_near_left", "singles_far_right", "singles_near_right",
    "far_service_left", "far_service_right", "near_service_left", "near_service_right",
    "far_centre_service", "near_centre_service",
)


def court_keypoints() -> np.ndarray:
    """The 14 keypoints (14, 3) in court coordinates, in KEYPOINT_NAMES order."""
    d, s, b, v = DOUBLES_HALF_WIDTH, SINGLES_HALF_WIDTH, BASELINE_Y, SERVICE_LINE_Y
    xy = [(-d, b), (d, b), (-d, -b), (d, -b), (-s, b), (-s, -b), (s, b), (s, -b),
          (-s, v), (s, v), (-s, -v), (s, -v), (0.0, v), (0.0, -v)]
    return np.array([(x, y, 0.0) for x, y in xy])
