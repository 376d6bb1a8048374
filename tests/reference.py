"""An independent numpy reference of the paper's equations, for tests only.

Written from the paper (and the conventions decided in docs/decisions.md), in float64
with numpy's own SVD and pseudo-inverse: not a port of the C core. Where the
two disagree beyond float32 round-off, one of them misreads the paper.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

G = 9.81
E1, E2, E3 = np.eye(3)
RANK_TOL = 1e-3
TIE_TOL = 1e-4

# Crazyflie layout: M1 front-right, M2 rear-right, M3 rear-left, M4 front-left
ROTOR_SIGNS = np.array([[1, -1], [-1, -1], [-1, 1], [1, 1]], dtype=float)
# drag torque sign: M1, M3 spin counter-clockwise -> reaction torque along -axis
KAPPA = np.array([-1.0, 1.0, -1.0, 1.0])


def rot(axis: str, a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    if axis == "x":
        return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    if axis == "y":
        return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def hat(v: np.ndarray) -> np.ndarray:
    return np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])


def vee(m: np.ndarray) -> np.ndarray:
    return np.array([m[2, 1], m[0, 2], m[1, 0]])


def quat_to_R(q: np.ndarray) -> np.ndarray:
    """(w, x, y, z) -> rotation matrix, via the Rodrigues form R = I + 2w[v]x + 2[v]x^2."""
    q = np.asarray(q, dtype=float) / np.linalg.norm(q)
    w, v = q[0], q[1:]
    return np.eye(3) + 2 * w * hat(v) + 2 * hat(v) @ hat(v)


def R_to_quat(R: np.ndarray) -> np.ndarray:
    """Rotation matrix -> (w, x, y, z), from the eigenvector of Bar-Itzhack's K matrix."""
    K = np.array(
        [
            [R[0, 0] - R[1, 1] - R[2, 2], R[1, 0] + R[0, 1], R[2, 0] + R[0, 2], R[2, 1] - R[1, 2]],
            [R[1, 0] + R[0, 1], R[1, 1] - R[0, 0] - R[2, 2], R[2, 1] + R[1, 2], R[0, 2] - R[2, 0]],
            [R[2, 0] + R[0, 2], R[2, 1] + R[1, 2], R[2, 2] - R[0, 0] - R[1, 1], R[1, 0] - R[0, 1]],
            [R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1], R[0, 0] + R[1, 1] + R[2, 2]],
        ]
    ) / 3.0
    w, V = np.linalg.eigh(K)
    x, y, z, qw = V[:, np.argmax(w)]
    q = np.array([qw, x, y, z])
    return q if q[0] >= 0 else -q


@dataclass
class RefModule:
    position: tuple[float, float]
    yaw: float
    tilts: list[tuple[float, float]]  # (roll, pitch) per rotor
    mass: float = 0.135
    size: tuple[float, float, float] = (0.12, 0.12, 0.06)
    rotor_offset: float = 0.035
    max_thrust: tuple[float, float, float, float] = (1.0, 1.0, 1.0, 1.0)
    km_over_kf: float = 0.008
    inertia: np.ndarray | None = None


def ref_from_spec(spec) -> list[RefModule]:  # type: ignore[no-untyped-def]
    """Turn an hmodquad StructureSpec into the reference's plain modules (data only)."""
    out = []
    for m in spec.modules:
        p = m.params
        out.append(
            RefModule(
                position=m.position,
                yaw=m.yaw,
                tilts=list(m.tilts),
                mass=p.mass,
                size=p.size,
                rotor_offset=p.rotor_offset,
                max_thrust=p.max_thrust,
                km_over_kf=p.km_over_kf,
                inertia=None if p.inertia is None else np.array(p.inertia),
            )
        )
    return out


@dataclass
class RefStructure:
    mass: float
    com: np.ndarray
    inertia: np.ndarray
    A: np.ndarray
    rotor_R: np.ndarray  # (4n, 3, 3): ^S R_{P_ij}
    max_thrust: np.ndarray


def structure(modules: list[RefModule]) -> RefStructure:
    masses = np.array([m.mass for m in modules])
    centres = np.array([[m.position[0], m.position[1], 0.0] for m in modules])
    M = masses.sum()
    com = masses @ centres / M
    inertia = np.zeros((3, 3))
    cols, rotor_R, max_thrust = [], [], []
    for m, c in zip(modules, centres):
        R_SM = rot("z", m.yaw)
        a, b, h = m.size
        I_m = m.inertia if m.inertia is not None else m.mass / 12 * np.diag([b * b + h * h, a * a + h * h, a * a + b * b])
        d = c - com
        inertia += R_SM @ I_m @ R_SM.T + m.mass * (d @ d * np.eye(3) - np.outer(d, d))
        for j in range(4):
            roll, pitch = m.tilts[j]
            R_MP = rot("y", pitch) @ rot("x", roll)  # eq. (ori)
            axis = R_SM @ R_MP @ E3
            p = d + R_SM @ np.array([*(ROTOR_SIGNS[j] * m.rotor_offset), 0.0])
            # eqs. (fstructure), (taustructure), (Acomponents)
            cols.append(np.concatenate([axis, np.cross(p, axis) + KAPPA[j] * m.km_over_kf * axis]))
            rotor_R.append(R_SM @ R_MP)
            max_thrust.append(m.max_thrust[j])
    return RefStructure(M, com, inertia, np.array(cols).T, np.array(rotor_R), np.array(max_thrust))


def rank(A: np.ndarray) -> int:
    s = np.linalg.svd(A, compute_uv=False)
    return int(np.sum(s > RANK_TOL * s[0]))


def _closest_in_span(basis: np.ndarray, prefs: list[np.ndarray]) -> np.ndarray:
    """Unit vector of span(basis columns) closest to the first preferred axis that projects well."""
    Q, _ = np.linalg.qr(basis)
    for e in prefs:
        p = Q @ (Q.T @ e)
        if np.linalg.norm(p) > 0.1:
            return p / np.linalg.norm(p)
    return Q[:, 0]


ORIENT_TOL = 1e-3  # |cos| below which a reference direction counts as perpendicular


def _signed(v: np.ndarray, refs: list[np.ndarray]) -> np.ndarray:
    for r in refs:
        d = v @ r
        if abs(d) > ORIENT_TOL:
            return v if d > 0 else -v
    return v


def fframe(s: RefStructure) -> tuple[np.ndarray, np.ndarray, int]:
    """(^S R_F, singular values of A_f, rank(A_f)) by the paper's definition and our tie rule."""
    Af = s.A[:3]
    U, sig, _ = np.linalg.svd(Af)
    rf = int(np.sum(sig > RANK_TOL * sig[0]))
    mean = Af.sum(axis=1)
    tied = sig >= sig[0] * (1 - TIE_TOL)
    z = U[:, 0] if tied.sum() == 1 else _closest_in_span(U[:, tied], [E3, E1, E2])
    z = _signed(z, [mean / np.linalg.norm(mean), E3, E1])
    if rf == 1:
        for c in range(Af.shape[1]):
            if Af[:, c] @ z > 0:
                return s.rotor_R[c], sig, rf
    # largest thrust on the plane normal to z: restrict Af Af^T to that plane
    P = np.eye(3) - np.outer(z, z)
    Gp = P @ Af @ Af.T @ P
    w, V = np.linalg.eigh(Gp)
    order = np.argsort(w)[::-1]
    s1, s2 = np.sqrt(max(w[order[0]], 0)), np.sqrt(max(w[order[1]], 0))
    if s1 - s2 <= TIE_TOL * sig[0]:
        x = _closest_in_span(V[:, order[:2]], [E1, E2])
    else:
        x = V[:, order[0]]
    x = _signed(x - (x @ z) * z, [E1, E2, E3])
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(z, x), z]), sig, rf


def allocation(s: RefStructure, R_SF: np.ndarray, dof: int) -> tuple[np.ndarray, str]:
    """B (A4, A5 or A) for the DOF, and the 5-DOF axis used ('x' or 'y')."""
    Af, At = s.A[:3], s.A[3:]
    x, y, z = R_SF.T
    if dof == 4:
        return np.vstack([z @ Af, At]), "x"
    if dof == 5:
        B = np.vstack([z @ Af, x @ Af, At])
        if rank(B) == 5:
            return B, "x"
        return np.vstack([z @ Af, y @ Af, At]), "y"
    return s.A.copy(), "x"


def hover_thrusts(s: RefStructure, R_SF: np.ndarray, dof: int) -> np.ndarray:
    B, _ = allocation(s, R_SF, dof)
    W = s.mass * G
    w = np.concatenate([W * R_SF[:, 2], np.zeros(3)]) if dof == 6 else np.r_[W, np.zeros(dof - 1)]
    return np.linalg.pinv(B) @ w


def desired_attitude(dof: int, a_r: np.ndarray, yaw: float, pitch: float, roll: float) -> np.ndarray:
    """^W R_F^d: eqs. (direction4), (direction5), and Rot(z) Rot(y) Rot(x) for 6 DOF."""
    if dof == 6:
        return rot("z", yaw) @ rot("y", pitch) @ rot("x", roll)
    zc = a_r / np.linalg.norm(a_r)
    if dof == 4:
        xc = np.array([np.cos(yaw), np.sin(yaw), 0.0])
        y = np.cross(zc, xc)
        y /= np.linalg.norm(y)
        return np.column_stack([np.cross(y, zc), y, zc])
    x = rot("z", yaw) @ rot("y", pitch) @ E1
    y = np.cross(zc, x)
    y /= np.linalg.norm(y)
    return np.column_stack([x, y, np.cross(x, y)])


MIN_LIFT, MAX_LIFT = 0.3, 2.0  # g: hmq_control.h's envelope


def envelope(a: np.ndarray, max_tilt: float) -> np.ndarray:
    """The controller's envelope (hmq_control.h): lift in [0.3, 2] g, lean within max_tilt of vertical."""
    z = float(np.clip(a[2], MIN_LIFT * G, MAX_LIFT * G))
    h, h_max = float(np.hypot(a[0], a[1])), z * np.tan(max_tilt)
    k = h_max / h if h > h_max else 1.0
    return np.array([k * a[0], k * a[1], z])


def control(
    s: RefStructure,
    R_SF: np.ndarray,
    dof: int,
    gains: dict[str, np.ndarray],
    pos: np.ndarray,
    vel: np.ndarray,
    quat: np.ndarray,
    omega: np.ndarray,
    ref: dict[str, object],
) -> tuple[np.ndarray, np.ndarray]:
    """(u, wrench) by the paper's Section "Control" with the frame decisions of docs/decisions.md."""
    B, axis5 = allocation(s, R_SF, dof)
    a_r = envelope(
        np.diag(gains["kp"]) @ (ref["pos"] - pos)  # type: ignore[operator]
        + np.diag(gains["kv"]) @ (ref["vel"] - vel)  # type: ignore[operator]
        + G * E3
        + ref["acc"],  # type: ignore[operator]
        float(gains.get("max_tilt", np.radians(35.0))),
    )
    R_WS = quat_to_R(quat)
    R = R_WS @ R_SF
    Rd = desired_attitude(dof, a_r, ref["yaw"], ref["pitch"], ref["roll"])  # type: ignore[arg-type]
    e_R = 0.5 * vee(Rd.T @ R - R.T @ Rd)
    e_w = R_SF.T @ omega - R.T @ np.array([0.0, 0.0, ref["yaw_rate"]])
    a_R = np.asarray(ref.get("alpha", np.zeros(3))) - np.diag(gains["kR"]) @ e_R - np.diag(gains["kw"]) @ e_w
    tau = s.inertia @ (R_SF @ a_R) + np.cross(omega, s.inertia @ omega)
    F = s.mass * a_r
    if dof == 4:
        w = np.r_[F @ R[:, 2], tau]
    elif dof == 5:
        w = np.r_[F @ R[:, 2], F @ R[:, 1 if axis5 == "y" else 0], tau]
    else:
        w = np.r_[R_WS.T @ F, tau]
    return np.linalg.pinv(B) @ w, w


def rigid_body_derivative(
    s: RefStructure, state: np.ndarray, thrusts: np.ndarray
) -> np.ndarray:
    """Newton-Euler, eqs. (newton) and (euler): state = [p, v, q(wxyz), w(S)]."""
    v, q, w = state[3:6], state[6:10], state[10:13]
    wrench = s.A @ thrusts
    acc = quat_to_R(q) @ wrench[:3] / s.mass - G * E3
    dw = np.linalg.solve(s.inertia, wrench[3:] - np.cross(w, s.inertia @ w))
    qw, qv = q[0], q[1:]
    dq = 0.5 * np.r_[-qv @ w, qw * w + np.cross(qv, w)]
    return np.concatenate([v, acc, dq, dw])


def rk4_step(s: RefStructure, state: np.ndarray, thrusts: np.ndarray, dt: float) -> np.ndarray:
    k1 = rigid_body_derivative(s, state, thrusts)
    k2 = rigid_body_derivative(s, state + 0.5 * dt * k1, thrusts)
    k3 = rigid_body_derivative(s, state + 0.5 * dt * k2, thrusts)
    k4 = rigid_body_derivative(s, state + dt * k3, thrusts)
    out = state + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    out[6:10] /= np.linalg.norm(out[6:10])
    return out


def refusal(s: RefStructure) -> str | None:
    """Why a structure cannot be configured ('rank' or 'allocation'), or None if it can."""
    dof = rank(s.A)
    if dof < 4:
        return "rank"
    R_SF, _, _ = fframe(s)
    B, _ = allocation(s, R_SF, dof)
    return "allocation" if rank(B) < dof else None
