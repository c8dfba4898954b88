"""Plane geometry that the robot env and its classical controller share (numpy only)."""

from __future__ import annotations

import numpy as np


def wrap(angle):
    """Angle(s) wrapped to [-pi, pi)."""
    return (np.asarray(angle) + np.pi) % (2 * np.pi) - np.pi
