"""`hmodquad motor-fit`: a known curve recovered from noisy thrust-stand samples, and bad CSVs refused."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import yaml

from hmodquad.cli import main
from hmodquad.motor import curve_problem
from hmodquad.motor_fit import Samples, constrained_curve, fit

SIGMA_N = 0.004  # a load cell's noise, N per sample
TRUE = (0.012, 0.22, 0.78)
Z = 5.0  # standard errors: a bound a correct fit crosses with probability ~1e-6 per coefficient


def stand(path: Path, rows: list[tuple[float, ...]], header: str = "command,thrust_N") -> str:
    path.write_text(header + "\n" + "\n".join(",".join(f"{v:.6f}" for v in r) for r in rows) + "\n")
    return str(path)


def standard_errors(jacobian: np.ndarray) -> np.ndarray:
    """Least squares' standard errors: sqrt(diag(sigma^2 (J^T J)^-1)) at the truth."""
    return np.sqrt(np.diag(SIGMA_N**2 * np.linalg.inv(jacobian.T @ jacobian)))


def test_motor_fit_recovers_a_known_curve_from_noisy_samples(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rng = np.random.default_rng(21)
    u = np.repeat(np.linspace(0.1, 1.0, 19), 2)  # a sweep up and one down: 38 points
    t = TRUE[0] + TRUE[1] * u + TRUE[2] * u * u + rng.normal(0, SIGMA_N, len(u))
    path = stand(tmp_path / "stand.csv", list(zip(u, t)))
    assert main(["motor-fit", path, "--json"]) == 0
    r = json.loads(capsys.readouterr().out)
    se = standard_errors(np.column_stack([np.ones_like(u), u, u * u]))
    assert np.all(np.abs(np.array(r["thrust_curve"]) - TRUE) <= Z * se), (r["thrust_curve"], se)
    # the residual is the noise: RMS^2 / sigma^2 ~ chi^2(n - 3) / n, within [0.5, 1.5] here with margin
    assert 0.5 * SIGMA_N < r["residual_rms_n"] < 1.5 * SIGMA_N
    assert r["max_thrust"] == pytest.approx(sum(r["thrust_curve"]))
    # the printed block is a structure file's motor block, and the file takes it
    assert main(["motor-fit", path, "--idle", "0.05"]) == 0
    text = capsys.readouterr().out
    block = yaml.safe_load(text[text.index("motor:") :])
    assert block["motor"]["idle"] == 0.05 and np.allclose(block["motor"]["thrust_curve"], r["thrust_curve"], rtol=1e-5)
    structure = tmp_path / "s.yaml"
    structure.write_text(yaml.safe_dump({"defaults": block, "modules": [{"position": [0, 0], "tilt": {"pitch": 10}}]}))
    assert main(["design", str(structure)]) == 0
    assert "idle 0.0500" in capsys.readouterr().out


def test_motor_fit_recovers_the_voltage_dependence(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rng = np.random.default_rng(4)
    k_true, v_ref = 1.9, 7.6
    u = np.repeat(np.linspace(0.15, 1.0, 12), 4)
    v = np.tile([8.3, 7.9, 7.4, 6.9], 12)  # four sweeps as the pack drains
    shape = TRUE[0] + TRUE[1] * u + TRUE[2] * u * u
    t = shape * (v / v_ref) ** k_true + rng.normal(0, SIGMA_N, len(u))
    path = stand(tmp_path / "stand.csv", list(zip(u, t, v)), "time_s,command,thrust_N,voltage_V".replace("time_s,", ""))
    assert main(["motor-fit", path, "--json", "--voltage-ref", str(v_ref)]) == 0
    r = json.loads(capsys.readouterr().out)
    s = (v / v_ref) ** k_true
    J = np.column_stack([s, u * s, u * u * s, shape * s * np.log(v / v_ref)])  # d model / d (c0, c1, c2, k)
    se = standard_errors(J)
    assert np.all(np.abs(np.array(r["thrust_curve"]) - TRUE) <= Z * se[:3]), (r["thrust_curve"], se)
    assert abs(r["voltage"]["exponent"] - k_true) <= Z * se[3]
    assert r["voltage"]["v_ref"] == v_ref and r["voltage"]["range"] == [6.9, 8.3]
    assert r["voltage"]["residual_rms_n"] < 1.5 * SIGMA_N < r["voltage"]["residual_rms_without_n"]
    assert main(["motor-fit", path]) == 0
    assert "thrust ~ (V / " in capsys.readouterr().out


def test_the_fit_obeys_the_structure_files_checks_where_the_data_would_not() -> None:
    # an ESC's dead zone and a saturating top pull a free quadratic to T(0) < 0 and a falling end
    u = np.linspace(0.0, 1.0, 21)
    t = np.clip(1.1 * (u - 0.1), 0.0, 0.8)
    free = np.polyfit(u, t, 2)[::-1]
    assert curve_problem(tuple(free)) is not None
    c, _ = constrained_curve(u, t)
    assert curve_problem(c) is None
    result = fit(Samples(u, t, None))
    assert curve_problem(result.curve) is None and result.residual_rms_n > 0


def test_samples_below_idle_are_left_out(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    u = np.linspace(0.0, 1.0, 21)
    t = np.where(u < 0.1, 0.0, 0.2 * u + 0.8 * u * u)  # the dead zone below 0.1
    path = stand(tmp_path / "s.csv", list(zip(u, t)))
    assert main(["motor-fit", path, "--idle", "0.1", "--json"]) == 0
    r = json.loads(capsys.readouterr().out)
    assert r["left_out_below_idle"] == 2 and r["samples"] == 19
    np.testing.assert_allclose(r["thrust_curve"], [0.0, 0.2, 0.8], atol=1e-9)
    assert r["residual_max_n"] < 1e-9


BAD_CSVS = {
    "empty": ("", "empty"),
    "no thrust column": ("command,force\n0.1,0.1\n", "no column 'thrust_N'"),
    "no header": ("0.1,0.05\n0.2,0.1\n", "no column 'command'"),
    "column twice": ("command,thrust_N,command\n0.1,0.1,0.1\n", "named twice"),
    "not a number": ("command,thrust_N\n0.1,0.05\n0.2,heavy\n", "line 3: thrust_N: 'heavy' is not a number"),
    "short row": ("command,thrust_N\n0.1,0.05\n0.2\n", "line 3: thrust_N: missing"),
    "nan": ("command,thrust_N\n0.1,nan\n", "line 2: thrust_N: must be finite"),
    "command above 1": ("command,thrust_N\n1.2,0.9\n", "line 2: command: the board's command lies in [0, 1]"),
    "command in per cent": ("command,thrust_N\n50,0.4\n", "lies in [0, 1]"),
    "negative voltage": ("command,thrust_N,voltage_V\n0.5,0.4,-7\n", "voltage_V: must be > 0"),
    "too few": ("command,thrust_N\n0.1,0.05\n0.5,0.3\n1.0,0.9\n", "3 samples"),
    "two commands": ("command,thrust_N\n0.1,0.05\n0.1,0.06\n1.0,0.9\n1.0,0.92\n", "only 2 distinct commands"),
    "falling": ("command,thrust_N\n0.1,0.9\n0.4,0.6\n0.7,0.3\n1.0,0.0\n", "does not rise"),
    "one voltage": ("command,thrust_N,voltage_V\n0.1,0.05,7.6\n0.4,0.2,7.6\n0.7,0.5,7.6\n1.0,0.9,7.6\n0.5,0.3,7.6\n",
                    "needs a range"),
}


@pytest.mark.parametrize("case", sorted(BAD_CSVS))
def test_bad_csvs_get_one_line_naming_the_file_and_exit_2(case: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    text, words = BAD_CSVS[case]
    path = tmp_path / "bad.csv"
    path.write_text(text)
    assert main(["motor-fit", str(path)]) == 2
    out, err = capsys.readouterr()
    lines = err.strip().splitlines()
    assert out == "" and len(lines) == 1, err
    assert str(path) in lines[0] and words in lines[0], lines[0]


def test_motor_fit_option_refusals(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = stand(tmp_path / "s.csv", [(u, 0.2 * u + 0.8 * u * u) for u in np.linspace(0.1, 1, 10)])
    for argv, words in ((["--idle", "1.2"], "--idle"), (["--voltage-ref", "7.6"], "no voltage_V column"),
                        (["--voltage-ref", "-1"], "--voltage-ref")):  # fmt: skip
        assert main(["motor-fit", path, *argv]) == 2
        assert words in capsys.readouterr().err
    assert main(["motor-fit", str(tmp_path / "missing.csv")]) == 2
    assert "cannot read" in capsys.readouterr().err
