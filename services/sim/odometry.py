"""Odometry with drift: dead reckoning of noisy planar increments, deterministic from the seed.

Every ``step_m`` of distance driven, the true planar increment (dx, dy, dyaw in the base frame) is
corrupted by white noise of standard deviation ``sigma * sqrt(step_m)`` (a random walk per metre driven,
the usual wheel-odometry model) and integrated. The estimate starts at the true pose, so the ``odom``
frame coincides with the course frame at ``t = 0`` and drifts from it later. The error is a planar
correction ``D`` with ``T_odom_base(est) = D @ T_odom_base(true)``; height, roll and pitch stay true (as an
IMU and the terrain give them). The covariance of (x, y, yaw) is propagated with the same increments.
Steps are computed in chunks on demand, each chunk from its own generator ``[seed, chunk]``, so the
result at a given distance depends only on the seed.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

from common.geometry import rot_z, translation

F64 = NDArray[np.float64]
#: Steps per chunk.
CHUNK = 1024
#: Fixed variances of z [m^2], roll and pitch [rad^2] in the published covariance (IMU / terrain).
Z_VAR_M2 = 1e-4
TILT_VAR_RAD2 = math.radians(0.2) ** 2

Planar = Callable[[float], tuple[float, float, float]]


class Drift:
    """Odometry error as a function of the distance driven ``s`` [m] along a planar path ``planar(s)``."""

    def __init__(self, planar: Planar, seed: int, sigma_xy_m_per_sqrt_m: float, sigma_yaw_rad_per_sqrt_m: float,
                 step_m: float = 0.05) -> None:
        self.planar = planar
        self.seed = seed
        self.sigma = np.array([sigma_xy_m_per_sqrt_m, sigma_xy_m_per_sqrt_m, sigma_yaw_rad_per_sqrt_m])
        self.step_m = step_m
        # per knot k (s = k * step_m): error (dx, dy, dyaw) of the estimate, and its covariance
        self._err: list[F64] = []
        self._cov: list[F64] = []
        self._est = np.array(planar(0.0), np.float64)
        self._P = np.zeros((3, 3))

    def _chunk(self) -> None:
        n = len(self._err) * CHUNK
        s = (n + np.arange(CHUNK + 1)) * self.step_m
        true = np.array([self.planar(float(v)) for v in s])
        dxy = true[1:, :2] - true[:-1, :2]
        yaw = true[:-1, 2]
        c, sn = np.cos(yaw), np.sin(yaw)
        body = np.stack([c * dxy[:, 0] + sn * dxy[:, 1], -sn * dxy[:, 0] + c * dxy[:, 1],
                         _wrap(true[1:, 2] - true[:-1, 2])], axis=1)
        rng = np.random.default_rng([self.seed, 11, len(self._err)])
        noisy = body + rng.standard_normal((CHUNK, 3)) * self.sigma * math.sqrt(self.step_m)
        est = np.empty((CHUNK + 1, 3))
        est[0] = self._est
        est[1:, 2] = est[0, 2] + np.cumsum(noisy[:, 2])
        yaw_e = est[:-1, 2]
        ce, se = np.cos(yaw_e), np.sin(yaw_e)
        est[1:, 0] = est[0, 0] + np.cumsum(ce * noisy[:, 0] - se * noisy[:, 1])
        est[1:, 1] = est[0, 1] + np.cumsum(se * noisy[:, 0] + ce * noisy[:, 1])
        self._err.append(_correction(true[:-1], est[:-1]))
        self._cov.append(self._propagate(est, noisy))
        self._est = est[-1]

    def _propagate(self, est: F64, noisy: F64) -> F64:
        """Covariance of (x, y, yaw) at the chunk's knots: P <- F P F^T + G Q G^T per step."""
        Q = np.diag((self.sigma**2) * self.step_m)
        out = np.empty((CHUNK, 3, 3))
        P = self._P
        for k in range(CHUNK):
            out[k] = P
            c, s = math.cos(est[k, 2]), math.sin(est[k, 2])
            dx, dy = c * noisy[k, 0] - s * noisy[k, 1], s * noisy[k, 0] + c * noisy[k, 1]
            F = np.array([[1.0, 0.0, -dy], [0.0, 1.0, dx], [0.0, 0.0, 1.0]])
            G = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
            P = F @ P @ F.T + G @ Q @ G.T
        self._P = P
        return out

    def _at(self, s: float, layers: list[F64]) -> F64:
        k = max(s, 0.0) / self.step_m
        i = int(k)
        while len(self._err) * CHUNK <= i + 1:
            self._chunk()
        a, b = layers[i // CHUNK][i % CHUNK], layers[(i + 1) // CHUNK][(i + 1) % CHUNK]
        out: F64 = a + (k - i) * (b - a)
        return out

    def correction(self, s: float) -> F64:
        """D (4, 4) at distance ``s`` [m]: maps the true base pose to the estimated one (planar)."""
        dx, dy, dyaw = self._at(s, self._err)
        T: F64 = translation(dx, dy, 0.0) @ rot_z(dyaw)
        return T

    def covariance(self, s: float) -> F64:
        """(6, 6) pose covariance (x, y, z, roll, pitch, yaw) [m^2, rad^2] of the estimate at ``s`` [m]."""
        P = self._at(s, self._cov)
        cov = np.zeros((6, 6))
        cov[np.ix_([0, 1, 5], [0, 1, 5])] = P
        cov[2, 2] = Z_VAR_M2
        cov[3, 3] = cov[4, 4] = TILT_VAR_RAD2
        return cov


def _wrap(a: F64) -> F64:
    out: F64 = np.remainder(a + math.pi, 2 * math.pi) - math.pi
    return out


def _correction(true: F64, est: F64) -> F64:
    """(n, 3) planar D = est * true^-1 as (tx, ty, dyaw): rotate by dyaw about the origin, then translate."""
    dyaw = _wrap(est[:, 2] - true[:, 2])
    c, s = np.cos(dyaw), np.sin(dyaw)
    tx = est[:, 0] - (c * true[:, 0] - s * true[:, 1])
    ty = est[:, 1] - (s * true[:, 0] + c * true[:, 1])
    return np.stack([tx, ty, dyaw], axis=1)
