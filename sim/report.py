"""What a run leaves behind: log.csv, metrics.json, and the plots a researcher would put in a paper."""

from __future__ import annotations

import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only, no display needed
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from hmodquad.design import euler_zyx_deg  # noqa: E402

from .physics import quat_to_matrix  # noqa: E402
from .runner import METRICS_AFTER_S, SimResult  # noqa: E402


def write_log(result: SimResult, path: Path) -> None:
    names = list(result.columns)
    data = np.column_stack([result.columns[n] for n in names])
    np.savetxt(path, data, delimiter=",", header=",".join(names), comments="", fmt="%.6g")


def _euler(columns: dict[str, np.ndarray], keys: tuple[str, str, str, str], R_right: np.ndarray | None = None) -> np.ndarray:
    quats = np.column_stack([columns[k] for k in keys])
    mats = [quat_to_matrix(q) if R_right is None else quat_to_matrix(q) @ R_right for q in quats]
    return np.unwrap(np.radians(np.array([euler_zyx_deg(R) for R in mats])), axis=0) * 180 / np.pi


def plot(result: SimResult, folder: Path, title: str) -> list[Path]:
    c = result.columns
    t = c["t"]
    paths = []

    fig = plt.figure(figsize=(6, 5))
    ax = fig.add_subplot(projection="3d")
    ax.plot(c["x_ref"], c["y_ref"], c["z_ref"], "--", color="0.4", label="reference")
    ax.plot(c["x"], c["y"], c["z"], color="C0", label="S (true)")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    ax.set_title(f"{title}: path")
    ax.legend()
    paths.append(_save(fig, folder / "path3d.png"))

    fig, ax = plt.subplots(figsize=(7, 3.2))
    for axis in "xyz":
        ax.plot(t, (c[axis] - c[f"{axis}_ref"]) * 1e3, label=f"e_{axis}")
    ax.plot(t, np.linalg.norm([c[a] - c[f"{a}_ref"] for a in "xyz"], axis=0) * 1e3, color="k", lw=0.8, label="|e|")
    ax.axvline(METRICS_AFTER_S, color="0.7", lw=0.8)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("position error (mm)")
    ax.set_title(f"{title}: position error ({result.metrics['pos_rmse_m'] * 1e3:.1f} mm RMSE after {METRICS_AFTER_S:g} s)")
    ax.legend(ncol=4, fontsize=8)
    ax.grid(alpha=0.3)
    paths.append(_save(fig, folder / "position_error.png"))

    S = _euler(c, ("qw", "qx", "qy", "qz"))
    F = _euler(c, ("qw", "qx", "qy", "qz"), result.structure.R_SF)
    F_ref = _euler(c, ("qw_ref", "qx_ref", "qy_ref", "qz_ref"))
    fig, axes = plt.subplots(3, 1, figsize=(7, 6), sharex=True)
    for k, (ax, name) in enumerate(zip(axes, ("roll", "pitch", "yaw"))):
        ax.plot(t, F_ref[:, k], "--", color="0.4", label="F reference")
        ax.plot(t, F[:, k], color="C1", label="F")
        ax.plot(t, S[:, k], color="C0", lw=0.8, label="S")
        ax.set_ylabel(f"{name} (deg)")
        ax.grid(alpha=0.3)
    axes[0].legend(ncol=3, fontsize=8)
    axes[0].set_title(f"{title}: attitude of S and of F ({result.metrics['att_rmse_deg']:.2f} deg RMSE of F)")
    axes[-1].set_xlabel("t (s)")
    paths.append(_save(fig, folder / "attitude.png"))

    fig, ax = plt.subplots(figsize=(7, 3.2))
    rotors = [k for k in c if k.startswith("u")]
    for k in rotors:
        ax.plot(t, c[k], lw=0.7)
    ax.axhline(0.0, color="r", lw=0.8)
    for limit in sorted(set(result.structure.max_thrust.tolist()) | set(result.structure.min_thrust.tolist()) - {0.0}):
        ax.axhline(limit, color="r", lw=0.8, ls="--")  # T(1) and, with a motor model, T(idle)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("commanded thrust (N)")
    ax.set_title(f"{title}: {len(rotors)} rotors against their limits")
    ax.grid(alpha=0.3)
    paths.append(_save(fig, folder / "thrusts.png"))
    return paths


def _save(fig: plt.Figure, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def write_outputs(result: SimResult, folder: Path, title: str) -> list[Path]:
    folder.mkdir(parents=True, exist_ok=True)
    write_log(result, folder / "log.csv")
    (folder / "metrics.json").write_text(json.dumps(result.metrics, indent=1) + "\n")
    return [folder / "log.csv", folder / "metrics.json", *plot(result, folder, title)]
