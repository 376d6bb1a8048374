"""World and body frame conventions: ENU / FLU (the Crazyflie's) against NED / FRD (MAVLink's).

The conversion is a change of basis on both sides of the attitude:
``R_ned_frd = T @ R_enu_flu @ B`` with T swapping east/north and flipping up
(x_n = y_e, y_n = x_e, z_n = -z_e) and B flipping the body's y and z
(forward-left-up to forward-right-down). T and B are their own inverses, so
the same formula converts back. Quaternions are (w, x, y, z).
"""

from __future__ import annotations

import numpy as np

T_ENU_NED = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
B_FLU_FRD = np.diag([1.0, -1.0, -1.0])


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    w, x, y, z = np.asarray(q, dtype=np.float64) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def matrix_to_quat(R: np.ndarray) -> np.ndarray:
    """Shepperd's method; the result has w >= 0."""
    tr = np.trace(R)
    k = int(np.argmax([tr, R[0, 0], R[1, 1], R[2, 2]]))
    if k == 0:
        s = 2.0 * np.sqrt(1.0 + tr)
        q = np.array([s / 4, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s])
    elif k == 1:
        s = 2.0 * np.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2])
        q = np.array([(R[2, 1] - R[1, 2]) / s, s / 4, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s])
    elif k == 2:
        s = 2.0 * np.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2])
        q = np.array([(R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, s / 4, (R[1, 2] + R[2, 1]) / s])
    else:
        s = 2.0 * np.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1])
        q = np.array([(R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, s / 4])
    q /= np.linalg.norm(q)
    return -q if q[0] < 0 else q


def enu_to_ned(pos: np.ndarray, quat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """An ENU position and FLU-body attitude as MAVLink's NED position and FRD-body attitude."""
    return T_ENU_NED @ np.asarray(pos, dtype=np.float64), matrix_to_quat(T_ENU_NED @ quat_to_matrix(quat) @ B_FLU_FRD)


def ned_to_enu(pos: np.ndarray, quat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The inverse of :func:`enu_to_ned` (the same change of basis: T and B are involutions)."""
    return T_ENU_NED @ np.asarray(pos, dtype=np.float64), matrix_to_quat(T_ENU_NED @ quat_to_matrix(quat) @ B_FLU_FRD)
