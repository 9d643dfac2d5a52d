"""Planar geometry shared by the radio, the worlds and the bodies."""

from __future__ import annotations

import numpy as np


_TWO_PI = 2 * np.pi


def wrap_angle(angle: np.ndarray | float, out: np.ndarray | None = None) -> np.ndarray | float:
    """`angle` (rad) wrapped to (-pi, pi], into `out` if given (which may be `angle`)."""
    wrapped = np.subtract(np.pi, angle, out=out)
    wrapped = np.remainder(wrapped, _TWO_PI, out=out)
    return np.subtract(np.pi, wrapped, out=out)
