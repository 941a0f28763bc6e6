"""The kernel's plant as a linear model when its nonlinear parts are off (the test oracles'
textbook Kalman filters use it): a double integrator per axis with dt."""

from __future__ import annotations

import numpy as np


def kinematic(dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``F (4, 4)``, ``B (4, 2)`` of x+ = F x + B u, and ``H (2, 4)`` of y = [I 0] x."""
    F = np.eye(4)
    F[0, 2] = F[1, 3] = dt
    Bu = np.zeros((4, 2))
    Bu[0, 0] = Bu[1, 1] = 0.5 * dt * dt
    Bu[2, 0] = Bu[3, 1] = dt
    H = np.hstack([np.eye(2), np.zeros((2, 2))])
    return F, Bu, H
