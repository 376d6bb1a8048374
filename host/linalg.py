"""The core's float32 SVD, rank and pseudo-inverse (``hmq_linalg.h``), for matrices up to 6 x 32."""

from __future__ import annotations

import ctypes as C
from dataclasses import dataclass

import numpy as np

from . import _native as N

RANK_TOL = 1e-3  # HMQ_RANK_TOL: sigma_i counts when > RANK_TOL * sigma_max


@dataclass(frozen=True)
class Svd:
    sigma: np.ndarray  # (rows,), descending
    u: np.ndarray  # (rows, rows), columns are left singular vectors
    _c: N.Svd


def _load(a: np.ndarray) -> tuple[object, int, int]:
    a = np.asarray(a, dtype=np.float64)
    if a.ndim != 2 or not (1 <= a.shape[0] <= N.LA_MAX_ROWS and 1 <= a.shape[1] <= N.LA_MAX_COLS):
        raise ValueError(f"matrix must be 1..{N.LA_MAX_ROWS} x 1..{N.LA_MAX_COLS}, got {a.shape}")
    buf = ((C.c_float * N.LA_MAX_COLS) * N.LA_MAX_ROWS)()
    for r in range(a.shape[0]):
        for c in range(a.shape[1]):
            buf[r][c] = a[r, c]
    return buf, a.shape[0], a.shape[1]


def svd(a: np.ndarray) -> Svd:
    buf, rows, cols = _load(a)
    out = N.Svd()
    N.check(N.lib().hmq_svd(buf, rows, cols, C.byref(out)))
    u = np.array([[out.u[r][i] for i in range(rows)] for r in range(rows)], dtype=np.float64)
    return Svd(np.array(out.sigma[:rows], dtype=np.float64), u, out)


def rank(a: np.ndarray, tol: float = RANK_TOL) -> int:
    return int(N.lib().hmq_svd_rank(C.byref(svd(a)._c), tol))


def pinv(a: np.ndarray, tol: float = RANK_TOL) -> np.ndarray:
    s = svd(a)
    out = ((C.c_float * N.LA_MAX_ROWS) * N.LA_MAX_COLS)()
    N.lib().hmq_svd_pinv(C.byref(s._c), tol, out)
    rows, cols = np.asarray(a).shape
    return np.array([[out[c][r] for r in range(rows)] for c in range(cols)], dtype=np.float64)
