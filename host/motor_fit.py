"""``hmodquad motor-fit``: a rotor's thrust curve from thrust-stand samples (docs/actuators.md).

The CSV has a header naming its columns: ``command`` (the board's command u in [0, 1]),
``thrust_N`` and, optionally, ``voltage_V`` (the battery or supply voltage during the sample); other
columns (a time stamp, say) are ignored. The fit is least squares of ``T(u) = c0 + c1 u + c2 u^2``
under the structure file's own checks (T(0) >= 0, increasing on [0, 1]), so what it prints is always
accepted. With voltages it fits ``T(u, V) = (c0 + c1 u + c2 u^2) (V / V_ref)^k``: the curve at V_ref
(the samples' median voltage unless told) and how thrust at one command moves with the battery.
Samples below ``idle`` (the ESC's dead zone, where a real motor gives nothing) are left out.
"""

from __future__ import annotations

import csv
import itertools
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .motor import Curve, curve_problem, thrust

COLUMNS = ("command", "thrust_N", "voltage_V")
CURVE_PARAMETERS = 3
# the structure file's checks as linear inequalities G c >= 0: c0 >= 0, T'(0) = c1 >= 0, T'(1) = c1 + 2 c2 >= 0
_G = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 1.0, 2.0]])


class MotorFitError(ValueError):
    """A CSV that cannot be fitted; the message names the file and, where it can, the line and column."""


@dataclass(frozen=True)
class Samples:
    command: np.ndarray
    thrust_n: np.ndarray
    voltage_v: np.ndarray | None


@dataclass(frozen=True)
class VoltageFit:
    v_ref: float  # V: the printed curve is the thrust at this voltage
    exponent: float  # k: at one command, thrust ~ (V / v_ref)^k
    residual_rms_n: float  # with the voltage term
    residual_rms_without_n: float  # the curve alone (no voltage term) over the same samples
    v_min: float
    v_max: float


@dataclass(frozen=True)
class MotorFit:
    samples: int  # fitted (command >= idle)
    left_out: int  # below idle
    curve: Curve
    idle: float | None
    residual_rms_n: float
    residual_max_n: float
    command_min: float
    command_max: float
    voltage: VoltageFit | None

    @property
    def max_thrust(self) -> float:
        return float(thrust(self.curve, 1.0))


def read_samples(path: str | Path) -> Samples:
    source = str(path)
    try:
        text = Path(path).read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise MotorFitError(f"{source}: cannot read: {getattr(e, 'strerror', None) or e}") from None
    rows = [(n, row) for n, row in enumerate(csv.reader(text.splitlines()), start=1) if any(c.strip() for c in row)]
    if not rows:
        raise MotorFitError(f"{source}: empty: a header (command,thrust_N[,voltage_V]) and samples expected")
    header_line, header = rows[0]
    names = [h.strip() for h in header]
    if len(set(names)) != len(names):
        raise MotorFitError(f"{source}: line {header_line}: a column named twice in {','.join(names)}")
    for needed in COLUMNS[:2]:
        if needed not in names:
            raise MotorFitError(f"{source}: line {header_line}: no column {needed!r} (the header must name "
                                f"command,thrust_N and optionally voltage_V; got {','.join(names)})")  # fmt: skip
    index = {c: names.index(c) for c in COLUMNS if c in names}
    values: dict[str, list[float]] = {c: [] for c in index}
    for line, row in rows[1:]:
        for column, k in index.items():
            if k >= len(row):
                raise MotorFitError(f"{source}: line {line}: {column}: missing (the row has {len(row)} fields)")
            cell = row[k].strip()
            try:
                x = float(cell)
            except ValueError:
                raise MotorFitError(f"{source}: line {line}: {column}: {cell!r} is not a number") from None
            if not math.isfinite(x):
                raise MotorFitError(f"{source}: line {line}: {column}: must be finite, got {cell}")
            if column == "command" and not 0.0 <= x <= 1.0:
                raise MotorFitError(f"{source}: line {line}: command: the board's command lies in [0, 1], got {x:g}")
            if column == "voltage_V" and not x > 0.0:
                raise MotorFitError(f"{source}: line {line}: voltage_V: must be > 0, got {x:g}")
            values[column].append(x)
    volts = np.array(values["voltage_V"]) if "voltage_V" in values else None
    return Samples(np.array(values["command"]), np.array(values["thrust_N"]), volts)


def constrained_curve(u: np.ndarray, t: np.ndarray, scale: np.ndarray | None = None) -> tuple[Curve, float]:
    """Least squares of t = (c0 + c1 u + c2 u^2) * scale under G c >= 0, and its sum of squared residuals.

    Convex: the optimum is the best feasible one among the least-squares solutions on every face
    (each subset of the constraints held as equalities), so all eight are tried.
    """
    X = np.column_stack([np.ones_like(u), u, u * u])
    if scale is not None:
        X = X * scale[:, None]
    best: tuple[float, np.ndarray] | None = None
    for k in range(4):
        for active in itertools.combinations(range(3), k):
            if active:
                _, sv, vt = np.linalg.svd(_G[list(active)])
                null = vt[len(active):].T  # the directions that keep the active constraints at 0
            else:
                null = np.eye(3)
            if null.shape[1] == 0:
                c = np.zeros(3)
            else:
                z, *_ = np.linalg.lstsq(X @ null, t, rcond=None)
                c = null @ z
            if np.any(_G @ c < -1e-12 * max(1.0, float(np.abs(c).max()))):
                continue
            sse = float(np.sum((X @ c - t) ** 2))
            if best is None or sse < best[0]:
                best = (sse, c)
    assert best is not None  # c = 0 is always feasible
    c = best[1]
    c = np.array([max(c[0], 0.0), max(c[1], 0.0), max(c[2], -0.5 * max(c[1], 0.0))])  # round-off onto the faces
    return (float(c[0]), float(c[1]), float(c[2])), best[0]


def _golden(f, lo: float, hi: float, tol: float = 1e-6) -> float:  # type: ignore[no-untyped-def]
    g = (math.sqrt(5) - 1) / 2
    a, b = lo, hi
    x1, x2 = b - g * (b - a), a + g * (b - a)
    f1, f2 = f(x1), f(x2)
    while b - a > tol:
        if f1 < f2:
            b, x2, f2 = x2, x1, f1
            x1 = b - g * (b - a)
            f1 = f(x1)
        else:
            a, x1, f1 = x1, x2, f2
            x2 = a + g * (b - a)
            f2 = f(x2)
    return 0.5 * (a + b)


def fit(samples: Samples, *, idle: float | None = None, v_ref: float | None = None, source: str = "samples") -> MotorFit:
    u, t, v = samples.command, samples.thrust_n, samples.voltage_v
    keep = u >= (idle or 0.0)
    u, t = u[keep], t[keep]
    v = v[keep] if v is not None else None
    need = CURVE_PARAMETERS + 1 + (1 if v is not None else 0)
    if len(u) < need:
        raise MotorFitError(f"{source}: {len(u)} samples at or above the idle command; at least {need} are needed "
                            "(about 10 across the range are better)")  # fmt: skip
    if len(np.unique(u)) < CURVE_PARAMETERS:
        raise MotorFitError(f"{source}: only {len(np.unique(u))} distinct commands; a curve needs at least 3")
    curve, sse = constrained_curve(u, t)
    problem = curve_problem(curve)
    if problem is not None:
        raise MotorFitError(f"{source}: the thrust does not rise with the command ({problem}): check the columns")
    voltage = None
    if v is not None:
        ref = float(np.median(v)) if v_ref is None else float(v_ref)
        if np.ptp(v) < 1e-3 * ref:
            raise MotorFitError(f"{source}: voltage_V: every sample at {ref:g} V; a voltage dependence needs a range "
                                "(fly the pack down between sweeps, or leave the column out)")  # fmt: skip
        ratio = v / ref
        k = _golden(lambda k: constrained_curve(u, t, ratio**k)[1], -2.0, 6.0)
        curve_v, sse_v = constrained_curve(u, t, ratio**k)
        voltage = VoltageFit(ref, float(k), math.sqrt(sse_v / len(u)), math.sqrt(sse / len(u)), float(v.min()), float(v.max()))
        curve, sse = curve_v, sse_v
        residual = thrust(curve, u) * ratio**k - t
    else:
        residual = thrust(curve, u) - t
    return MotorFit(
        samples=len(u), left_out=int((~keep).sum()), curve=curve, idle=idle,
        residual_rms_n=math.sqrt(sse / len(u)), residual_max_n=float(np.abs(residual).max()),
        command_min=float(u.min()), command_max=float(u.max()), voltage=voltage,
    )  # fmt: skip


def _num(x: float) -> str:
    return f"{x:.6g}"


def yaml_block(f: MotorFit) -> str:
    lines = ["motor:", f"  thrust_curve: [{', '.join(_num(c) for c in f.curve)}]  # N at u"
             + (f", at {f.voltage.v_ref:.2f} V" if f.voltage else "")]  # fmt: skip
    if f.idle is not None:
        lines.append(f"  idle: {_num(f.idle)}")
    return "\n".join(lines)


def to_json(f: MotorFit) -> dict[str, object]:
    out: dict[str, object] = {
        "samples": f.samples, "left_out_below_idle": f.left_out, "thrust_curve": list(f.curve), "idle": f.idle,
        "max_thrust": f.max_thrust, "residual_rms_n": f.residual_rms_n, "residual_max_n": f.residual_max_n,
        "command_range": [f.command_min, f.command_max], "yaml": yaml_block(f), "voltage": None,
    }  # fmt: skip
    if f.voltage is not None:
        vf = f.voltage
        out["voltage"] = {"v_ref": vf.v_ref, "exponent": vf.exponent, "residual_rms_n": vf.residual_rms_n,
                          "residual_rms_without_n": vf.residual_rms_without_n, "range": [vf.v_min, vf.v_max]}  # fmt: skip
    return out


def report(f: MotorFit, source: str) -> str:
    t1 = f.max_thrust
    lines = [
        f"motor-fit {source}: {f.samples} samples, command {f.command_min:.3f}..{f.command_max:.3f}"
        + (f" ({f.left_out} below idle {f.idle:g} left out)" if f.left_out else ""),
        f"  T(u) = {f.curve[0]:.5g} + {f.curve[1]:.5g} u + {f.curve[2]:.5g} u^2 N, T(1) = {t1:.4g} N",
        f"  residual RMS {f.residual_rms_n:.3g} N ({100 * f.residual_rms_n / t1:.2f} % of T(1)), max {f.residual_max_n:.3g} N",
    ]
    if f.voltage is not None:
        vf = f.voltage
        lo, hi = (vf.v_min / vf.v_ref) ** vf.exponent, (vf.v_max / vf.v_ref) ** vf.exponent
        lines += [
            f"  voltage: at one command thrust ~ (V / {vf.v_ref:.2f} V)^{vf.exponent:.2f}; the samples' "
            f"{vf.v_min:.2f}..{vf.v_max:.2f} V span {100 * (lo - 1):+.1f} % .. {100 * (hi - 1):+.1f} %",
            f"  residual RMS without the voltage term {vf.residual_rms_without_n:.3g} N, with it {vf.residual_rms_n:.3g} N",
            f"  the curve below is the thrust at {vf.v_ref:.2f} V: a Bolt flies it exactly only there (docs/actuators.md)",
        ]
    if f.idle is None:
        lines.append("  (no --idle: the structure file's board gives it; a Bolt's is 7000 / 65535 = 0.1068)")
    return "\n".join(lines) + "\n" + yaml_block(f)
