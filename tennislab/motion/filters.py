"""Time-series filters shared by the stages that smooth motion signals."""

from __future__ import annotations

import numpy as np


def moving_average(x: np.ndarray, width: int) -> np.ndarray:
    """Centred box filter of `width` frames along axis 0, edges held, same length as `x`."""
    x = np.asarray(x, dtype=float)
    if width <= 1:
        return x
    kernel = np.ones(width) / width
    pad = [(width // 2, width - 1 - width // 2)] + [(0, 0)] * (x.ndim - 1)
    padded = np.pad(x, pad, mode="edge")
    return np.apply_along_axis(np.convolve, 0, padded, kernel, mode="valid")
