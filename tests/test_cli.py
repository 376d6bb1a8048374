"""`hmodquad design`: presets, files, JSON, and clear refusals of bad files."""

import json
import math
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from hmodquad.cli import main

GOOD = textwrap.dedent(
    """\
    name: pair
    defaults:
      mass: 0.135
      size: [0.12, 0.12, 0.06]
      rotor_offset: 0.035
      max_thrust: 1.0
      km_over_kf: 0.008
    modules:
      - name: a
        position: [0.0, 0.0]
        tilt: {roll: 0, pitch: 30}
      - name: b
        position: [-0.12, 0.0]
        rotors:
          - {roll: 0, pitch: -30}
          - {roll: 0, pitch: -30}
          - {roll: 0, pitch: -30}
          - {roll: 0, pitch: -30}
    """
)


def run(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def write(tmp_path: Path, text: str, name: str = "s.yaml") -> str:
    p = tmp_path / name
    p.write_text(textwrap.dedent(text))
    return str(p)


@pytest.mark.parametrize(("name", "dof"), [("helix4", 4), ("rect5", 5), ("rect6", 6)])
def test_design_json_for_presets(capsys: pytest.CaptureFixture[str], name: str, dof: int) -> None:
    code, out, err = run(capsys, "design", name, "--json")
    assert code == 0 and err == ""
    r = json.loads(out)
    assert r["dof"] == r["rank"] == dof
    assert r["rank_force"] == dof - 3
    assert len(r["A"]) == 6 and len(r["A"][0]) == 4 * r["n_modules"]
    assert np.array(r["F"]).shape == (3, 3)
    assert np.array(r["inertia"]).shape == (3, 3) and len(r["com"]) == 3
    assert all(m["balanced"] for m in r["modules"])
    assert r["hover"]["feasible"] and 0 < r["hover"]["max_rotor_fraction"] < 1
    expected_F = np.eye(3) if dof > 4 else np.array(
        [[math.cos(math.radians(10)), 0, math.sin(math.radians(10))], [0, 1, 0], [-math.sin(math.radians(10)), 0, math.cos(math.radians(10))]]
    )
    np.testing.assert_allclose(r["F"], expected_F, atol=1e-6)


def test_design_summary_is_readable(capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _ = run(capsys, "design", "helix4")
    assert code == 0
    assert "controllable DOF   4" in out
    assert "pitch +10.00 deg" in out
    assert "hover              feasible" in out
    assert "balanced" in out


def test_design_of_a_file_matches_the_equivalent_preset(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _ = run(capsys, "design", write(tmp_path, GOOD), "--json")
    assert code == 0
    r = json.loads(out)
    _, preset_out, _ = run(capsys, "design", "rect5", "--json")
    p = json.loads(preset_out)
    assert r["name"] == "pair" and [m["name"] for m in r["modules"]] == ["a", "b"]
    np.testing.assert_allclose(r["A"], p["A"], atol=1e-6)
    assert r["dof"] == 5


def test_unbalanced_and_infeasible_structures_are_reported(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    text = """\
        modules:
          - position: [0, 0]
            tilt: {pitch: 30}
          - position: [0, -0.12]
            tilt: {pitch: -30}
          - position: [-0.12, 0]
            rotors: [{pitch: 40}, {pitch: 0}, {pitch: 0}, {pitch: 0}]
        """
    code, out, _ = run(capsys, "design", write(tmp_path, text), "--json")
    assert code == 0
    r = json.loads(out)
    assert [m["balanced"] for m in r["modules"]] == [True, True, False]
    code, out, _ = run(capsys, "design", write(tmp_path, text))
    assert "NOT balanced" in out


BAD_FILES = {
    "syntax": ("modules: [\n  - position: [0, 0\n", "", "YAML syntax error: line"),
    "top-level unknown key": ("modules: []\ncolour: red\n", "colour", "unknown key"),
    "missing modules": ("name: x\n", "modules", "missing"),
    "empty modules": ("modules: []\n", "modules", "non-empty list"),
    "unknown module key": ("modules:\n  - position: [0, 0]\n    colour: red\n", "modules[0].colour", "unknown key"),
    "missing position": ("modules:\n  - tilt: {pitch: 10}\n", "modules[0].position", "missing"),
    "position wrong type": ("modules:\n  - position: zero\n", "modules[0].position", "list of 2 numbers"),
    "bool is not a number": ("modules:\n  - position: [0, 0]\n    mass: true\n", "modules[0].mass", "expected a number"),
    "negative mass": ("modules:\n  - position: [0, 0]\n    mass: -0.1\n", "modules[0].mass", "must be > 0"),
    "zero size": ("defaults:\n  size: [0.12, 0, 0.06]\nmodules:\n  - position: [0, 0]\n", "defaults.size[1]", "must be > 0"),
    "nan": ("modules:\n  - position: [.nan, 0]\n", "modules[0].position[0]", "finite"),
    "tilt out of range": ("modules:\n  - position: [0, 0]\n    tilt: {pitch: 120}\n", "modules[0].tilt.pitch", "[-90, 90]"),
    "three rotors": (
        "modules:\n  - position: [0, 0]\n    rotors: [{pitch: 1}, {pitch: 1}, {pitch: 1}]\n",
        "modules[0].rotors",
        "expected 4 entries",
    ),
    "tilt and rotors": (
        "modules:\n  - position: [0, 0]\n    tilt: {pitch: 1}\n    rotors: [{}, {}, {}, {}]\n",
        "modules[0]",
        "not both",
    ),
    "overlap": ("modules:\n  - position: [0, 0]\n  - position: [0.05, 0]\n", "modules[1].position", "overlap"),
    "disconnected": ("modules:\n  - position: [0, 0]\n  - position: [0.5, 0]\n", "modules[1].position", "not docked"),
    "first module off origin": ("modules:\n  - position: [0.1, 0]\n", "modules[0].position", "first module"),
    "duplicate names": (
        "modules:\n  - {name: a, position: [0, 0]}\n  - {name: a, position: [-0.12, 0]}\n",
        "modules[1].name",
        "duplicate",
    ),
    "too many modules": (
        "modules:\n" + "".join(f"  - position: [{-0.12 * i:.2f}, 0]\n" for i in range(9)),
        "modules",
        "at most 8",
    ),
    "cannot fly": ("defaults:\n  km_over_kf: 0\nmodules:\n  - position: [0, 0]\n", "modules", "rank(A) < 4"),
    "max_thrust list of 3": (
        "modules:\n  - position: [0, 0]\n    max_thrust: [1, 1, 1]\n",
        "modules[0].max_thrust",
        "list of 4 numbers",
    ),
}


@pytest.mark.parametrize("case", sorted(BAD_FILES))
def test_bad_files_get_one_clear_message_and_exit_2(
    case: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    text, field, words = BAD_FILES[case]
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    code, out, err = run(capsys, "design", str(path))
    assert code == 2
    assert out == ""
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert str(path) in lines[0]
    if field:
        assert f": {field}: " in lines[0], lines[0]
    assert words in lines[0]


def test_unknown_preset_or_missing_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code, _, err = run(capsys, "design", "rect7")
    assert code == 2 and "neither a preset" in err and "helix4" in err
    code, _, err = run(capsys, "design", str(tmp_path / "nope.yaml"))
    assert code == 2 and "no such file" in err


def test_console_script_exit_code_and_no_traceback(tmp_path: Path) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("modules:\n  - position: [0, 0]\n    mass: -1\n")
    exe = Path(sys.executable).parent / "hmodquad"
    proc = subprocess.run([str(exe), "design", str(bad)], capture_output=True, text=True, check=False)
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr and "modules[0].mass" in proc.stderr
    ok = subprocess.run([str(exe), "design", "rect6", "--json"], capture_output=True, text=True, check=True)
    assert json.loads(ok.stdout)["dof"] == 6


@pytest.mark.parametrize("argv, message", [
    (["sweep", "campaign.yaml", "--workers", "0"], "--workers must be in [1, 1024], got 0"),
    (["prop-test", "helix4", "--uris", "udp://127.0.0.1:9", "--ratio", "0"], "--ratio must be within 1..65535, got 0"),
])  # fmt: skip
def test_commands_in_their_own_files_refuse_in_one_line_under_python_m(argv: list[str], message: str) -> None:
    """`python -m hmodquad.cli` ran cli.py as __main__, a second copy of it: the CliError that sweep_command.py
    raised (hmodquad.cli's) was not the one main() caught, and a bad option printed a traceback."""
    proc = subprocess.run([sys.executable, "-m", "hmodquad.cli", *argv], capture_output=True, text=True)
    assert proc.returncode == 2 and proc.stderr == f"hmodquad: error: {message}\n", proc.stderr
