"""`hmodquad sweep`: campaign files, draws, keys, the cache, failures, Dask (local and a separate
scheduler), and the replay command of a run giving that run's metrics again."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import textwrap
import time
from dataclasses import asdict, replace
from pathlib import Path

import pandas as pd
import pytest
from processes import descendants

from hmodquad.cli import main, parser
from hmodquad.control import Gains
from hmodquad.sim import campaign_run, overrides
from hmodquad.sim.campaign import load_campaign, parse_campaign
from hmodquad.sim.campaign_run import code_version, source_closure
from hmodquad.sim.sweep import Cache, SweepError, _check_workers
from hmodquad.sim.world import Imperfections

VENV_BIN = Path(sys.executable).parent
DETERMINISTIC = ("pos_rmse_m", "pos_max_m", "att_rmse_deg", "saturation_fraction")  # not the timings

# helix4 (one module, the cheapest flight) for 1.5 s: a whole session is a few simulated seconds
SMALL = """\
name: small
flights: [helix4]
duration: 1.5
runs: {runs}
vary:
  rotor_thrust_error: {{uniform: [0, 0.05]}}
  mass_error: {{uniform: [0, 0.1]}}
  ki: {{choice: [0, 3]}}
  radio_loss: {{choice: [0.01, 1.0]}}   # 1.0: no packet gets through, configure raises
group_by: [ki]
worst: 3
"""


def write(tmp_path: Path, text: str, name: str = "c.yaml") -> Path:
    p = tmp_path / name
    p.write_text(textwrap.dedent(text))
    return p


def sweep(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, dict, str]:
    code = main(["sweep", *argv, "--json"])
    out, err = capsys.readouterr()
    return code, (json.loads(out) if code == 0 else {}), err


def cache_entries(folder: Path) -> dict[str, tuple[int, bytes]]:
    return {p.name: (p.stat().st_mtime_ns, p.read_bytes()) for p in folder.glob("*/*.json")}


# ---- campaign files: every mistake is one line naming the field, exit 2 ----

BAD = [
    ("flights: [helix4]\nruns: 2\ncolour: red\n", "colour: unknown key"),
    ("flights: [helix4]\n", "runs: missing"),
    ("flights: [helix4]\nruns: 0\n", "runs: must be in [1, 100000]"),
    ("flights: [helix4]\nruns: 2.5\n", "runs: expected an integer"),
    ("runs: 2\n", "flights: missing"),
    ("flights: []\nruns: 2\n", "flights: expected a non-empty list"),
    ("flights: [helix5]\nruns: 2\n", "flights[0].experiment: expected one of helix4, rect5, rect6"),
    ("flights: [{experiment: helix4, pitch: 3}]\nruns: 2\n", "flights[0].pitch: pitch is rect5's"),
    ("flights: [{structure: nowhere.yaml, trajectory: 'hover:z=1'}]\nruns: 2\n", "flights[0].structure: 'nowhere.yaml' is neither"),
    ("flights: [{structure: helix4}]\nruns: 2\n", "flights[0].trajectory: missing"),
    ("flights: [{structure: helix4, trajectory: 'spiral:z=1'}]\nruns: 2\n", "flights[0].trajectory: unknown trajectory"),
    ("flights: [{structure: helix4, trajectory: 'hover:z=1,pitch=5'}]\nruns: 2\n", "flights[0]: a pitch reference needs 5"),
    ("flights: [helix4, helix4]\nruns: 2\n", "flights[1]: two flights are both called 'helix4'"),
    ("flights: [helix4]\nruns: 2\nduration: 1\n", "duration: must be more than 1 s"),
    ("flights: [helix4]\nruns: 2\nvary: {mass_eror: {uniform: [0, 1]}}\n", "vary.mass_eror: unknown setting 'mass_eror'"),
    ("flights: [helix4]\nruns: 2\nvary: {mass_error: {uniform: [0.1, 0]}}\n", "vary.mass_error.uniform: low must be below high"),
    ("flights: [helix4]\nruns: 2\nvary: {mass_error: {uniform: [-2, 0]}}\n", "vary.mass_error.uniform: mass_error must be in (-1, 10]"),
    ("flights: [helix4]\nruns: 2\nvary: {mass_error: {normal: [0, 0.1]}}\n", "vary.mass_error: a normal distribution is unbounded"),
    ("flights: [helix4]\nruns: 2\nvary: {mass_error: {normal: [0, 0.1], clip: [-1, 1]}}\n", "vary.mass_error.clip: mass_error must be"),
    ("flights: [helix4]\nruns: 2\nvary: {mass_error: {normal: [0, 0]}}\n", "vary.mass_error.normal[1]: the standard deviation"),
    ("flights: [helix4]\nruns: 2\nvary: {radio_loss: {choice: [0, 1.5]}}\n", "vary.radio_loss.choice[1]: radio_loss must be in [0, 1]"),
    ("flights: [helix4]\nruns: 2\nvary: {radio_loss: {choice: [0.1]}}\n", "vary.radio_loss.choice: expected a list of at least 2"),
    ("flights: [helix4]\nruns: 2\nvary: {mass_error: {integers: [0, 1]}}\n", "vary.mass_error.integers: mass_error is a real number"),
    ("flights: [helix4]\nruns: 2\nvary: {mass_error: {uniform: [0, 1], choice: [0, 1]}}\n", "vary.mass_error: give exactly one distribution"),
    ("flights: [helix4]\nruns: 2\nvary: {mass_error: 0.1}\n", "vary.mass_error: a constant belongs in set:"),
    ("flights: [helix4]\nruns: 2\nvary: {ki: {uniform: [-1, 3]}}\n", "vary.ki.uniform: ki must be in [0, 100] 1/s^3"),
    ("flights: [helix4]\nruns: 2\nvary: {kp_z: {choice: [0, 8]}}\n", "vary.kp_z.choice[0]: kp_z must be in (0, 400] 1/s^2"),
    ("flights: [helix4]\nruns: 2\nvary: {mocap_latency_us: {loguniform: [0, 20000]}}\n", "vary.mocap_latency_us.loguniform[0]: a loguniform"),
    ("flights: [helix4]\nruns: 2\nset: {mass_error: .nan}\n", "set.mass_error: must be finite"),
    ("flights: [helix4]\nruns: 2\nset: {mocap_latency_us: 1.5}\n", "set.mocap_latency_us: must be a whole number of us"),
    ("flights: [helix4]\nruns: 2\nset: {radio_loss: true}\n", "set.radio_loss: expected a number"),
    ("flights: [helix4]\nruns: 2\nset: {ki: 1}\nvary: {ki: {choice: [0, 3]}}\n", "vary.ki: also in set:"),
    ("flights: [helix4]\nruns: 2\nmetrics: [pos_rmse_m, speed]\n", "metrics[1]: unknown metric 'speed'"),
    ("flights: [helix4]\nruns: 2\ngroup_by: [ki]\n", "group_by[0]: 'ki' is not a quantity drawn by choice"),
    ("flights: [helix4]\nruns: 2\nimperfections: perfect\n", "imperfections: expected default or ideal"),
    ("flights: [helix4\nruns: 2\n", "YAML syntax error"),
    ("- 1\n- 2\n", "expected a mapping"),
]


@pytest.mark.parametrize(("text", "expected"), BAD, ids=[b[1].split(":")[0] for b in BAD])
def test_bad_campaign_files_are_refused_naming_the_field(tmp_path: Path, capsys: pytest.CaptureFixture[str], text: str, expected: str) -> None:
    path = write(tmp_path, text)
    code = main(["sweep", str(path), "--out", str(tmp_path / "out")])
    out, err = capsys.readouterr()
    assert code == 2 and out == ""
    assert err.startswith(f"hmodquad: error: {path}: ") and expected in err, err
    assert err.count("\n") == 1  # one line
    assert not (tmp_path / "out").exists()  # nothing was run or written


def test_bad_sweep_options_are_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = write(tmp_path, SMALL.format(runs=2))
    for argv, expected in [
        (["--workers", "0"], "--workers must be in [1, 1024]"),
        (["--workers", "1", "--scheduler", "tcp://127.0.0.1:1"], "not both"),
        (["--scheduler", "127.0.0.1:8786"], "expected a Dask address"),
    ]:
        assert main(["sweep", str(path), *argv]) == 2
        assert expected in capsys.readouterr().err


def test_a_structure_file_is_read_relative_to_the_campaign(tmp_path: Path) -> None:
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "quad.yaml").write_text("modules:\n  - position: [0, 0]\n    tilt: {roll: 0, pitch: 10}\n")
    c = parse_campaign({"flights": [{"structure": "quad.yaml", "trajectory": "hover:z=1"}], "runs": 1},
                       str(tmp_path / "sub" / "c.yaml"))  # fmt: skip
    assert c.flights[0].spec.name == "quad" and c.flights[0].duration_s == 20.0
    bad = {"flights": [{"structure": "quad.yaml", "trajectory": "hover:z=1"}], "runs": 1}
    (tmp_path / "sub" / "quad.yaml").write_text("modules: []\n")
    with pytest.raises(ValueError, match=r"flights\[0\]\.structure: .*quad.yaml: modules: expected a non-empty list"):
        parse_campaign(bad, str(tmp_path / "sub" / "c.yaml"))


# ---- draws and the plan ----


def _campaign(vary: dict, runs: int = 50, **top: object) -> object:
    return parse_campaign({"flights": ["helix4", {"experiment": "rect5", "pitch": -5}], "runs": runs, "vary": vary, **top}, "t.yaml")


def test_draws_stay_in_their_support_and_do_not_move_when_the_campaign_grows() -> None:
    vary = {"rotor_thrust_error": {"uniform": [0, 0.05]}, "mocap_latency_us": {"uniform": [0, 40000]},
            "com_offset_m": {"normal": [0.002, 0.002], "clip": [0, 0.005]}, "ki": {"choice": [0, 3]},
            "clock_drift_ppm": {"loguniform": [1, 100]}, "seed": {"integers": [0, 9]}}  # fmt: skip
    c = _campaign(vary, runs=400)
    draws = [c.draws(i)[0] for i in range(c.runs)]
    for name, dist in c.vary.items():
        lo, hi = dist.support()
        values = [d[name] for d in draws]
        assert all(lo <= v <= hi for v in values), name
        assert len(set(values)) > 1, name  # it does vary
    assert all(isinstance(d["mocap_latency_us"], int) and isinstance(d["seed"], int) for d in draws)
    assert {d["ki"] for d in draws} == {0.0, 3.0} and set(range(10)) == {d["seed"] for d in draws}
    clipped = sum(d["com_offset_m"] in (0.0, 0.005) for d in draws)
    assert 0 < clipped < 200  # the normal's clipped tails: about 16 % + 7 % of draws
    # more runs, or one more quantity: every earlier draw of every earlier quantity is unchanged
    grown = _campaign({**vary, "mass_error": {"uniform": [0, 0.1]}}, runs=800)
    for i in range(400):
        d = grown.draws(i)[0]
        assert {k: d[k] for k in vary} == draws[i]


def test_the_plan_applies_set_and_drawn_values_over_the_base() -> None:
    c = _campaign({"mass_error": {"uniform": [0, 0.1]}, "ki_z": {"choice": [1, 2]}}, runs=4,
                  set={"mocap_latency_us": 20000, "ki": 3}, imperfections="ideal")  # fmt: skip
    plan = c.plan()
    assert [r.flight for r in plan] == ["helix4", "rect5 pitch -5"] * 2  # run i flies flights[i % 2]
    assert [r.seed for r in plan] == [0, 1, 2, 3]  # the run's index unless seed is set or drawn
    for r in plan:
        expected = replace(Imperfections.ideal(), mocap_latency_us=20000, mass_error=r.values["mass_error"])
        assert r.imperfections == expected
        assert r.gains is not None and r.gains.ki == (3.0, 3.0, r.values["ki_z"])  # the vector, then one axis
        assert r.gains.kp == Gains.default().kp
        assert r.duration_s == (20.0 if r.flight == "helix4" else 22.0)  # the experiments' defaults


def test_every_replay_command_parses_back_to_its_run() -> None:
    """What the replay command says is exactly the run: structure, trajectory, duration, seed, world, gains."""
    from hmodquad import cli

    vary = {name: {"choice": [0, 1]} if overrides.domain(name).integer else {"uniform": [0, 0.5]}
            for name in overrides.IMPERFECTION_DOMAINS}  # fmt: skip
    vary |= {"kp": {"uniform": [4, 8]}, "kR_x": {"uniform": [100, 140]}, "ki": {"choice": [0, 3]}, "seed": {"integers": [0, 10**9]}}
    c = _campaign(vary, runs=6)
    for r in c.plan():
        argv = __import__("shlex").split(r.replay)
        assert argv[:2] == ["hmodquad", "sim"]
        args = parser().parse_args(argv[1:])
        assert args.seed == r.seed and args.duration == r.duration_s
        assert cli._imperfections(args) == r.imperfections
        assert cli._gains(args) == r.gains
        assert (args.experiment, args.pitch) == (("helix4", 0.0) if r.flight == "helix4" else ("rect5", -5.0))


def test_set_and_gain_options_refuse_what_is_wrong(capsys: pytest.CaptureFixture[str]) -> None:
    for argv, expected in [
        (["--set", "mass_eror=0.1"], "--set unknown setting 'mass_eror'"),
        (["--set", "mass_error"], "expected NAME=VALUE"),
        (["--set", "mass_error=-1"], "--set mass_error: must be in (-1, 10]"),
        (["--set", "radio_loss=nan"], "--set radio_loss: must be finite"),
        (["--set", "radio_loss=x"], "--set radio_loss: 'x' is not a number"),
        (["--set", "mocap_latency_us=1.5"], "must be a whole number of us"),
        (["--set", "mass_error=0.1", "--set", "mass_error=0.2"], "mass_error: given twice"),
        (["--set", "ki=3"], "ki: a gain; give it with --gain"),
        (["--gain", "mass_error=0.1"], "a world setting; give it with --set"),
        (["--gain", "kp=0"], "--gain kp: must be in (0, 400] 1/s^2"),
        (["--gain", "ki_w=1"], "unknown setting 'ki_w'"),
        (["--set", "seed=3"], "seed: give it with --seed"),
    ]:
        assert main(["sim", "helix4", "--duration", "2", *argv]) == 2, argv
        err = capsys.readouterr().err
        assert expected in err and err.count("\n") == 1, err


def test_a_setting_changes_the_flight(capsys: pytest.CaptureFixture[str]) -> None:
    """--set and --gain reach the simulated world and the modules (a 10 % mass error, then ki)."""
    results = []
    for extra in ([], ["--set", "mass_error=0.1"], ["--set", "mass_error=0.1", "--gain", "ki=3"]):
        assert main(["sim", "helix4", "--duration", "6", "--ideal", "--json", *extra]) == 0
        results.append(json.loads(capsys.readouterr().out)["pos_rmse_m"])
    ideal, heavy, integral = results
    assert heavy > 10 * ideal and heavy > 0.05  # a steady z error of about g 10 % / kp_z = 0.12 m
    assert integral < 0.75 * heavy


# ---- keys and the code version ----


def test_the_key_follows_everything_that_determines_a_run_and_nothing_else() -> None:
    run = _campaign({"mass_error": {"uniform": [0, 0.1]}}, runs=1).plan()[0]
    code = code_version()
    key = run.key(code)
    assert replace(run, index=7, flight="other", replay="x", values={}).key(code) == key
    changed = [
        replace(run, seed=run.seed + 1),
        replace(run, duration_s=run.duration_s + 0.5),
        replace(run, imperfections=replace(run.imperfections, mass_error=run.imperfections.mass_error + 1e-12)),
        replace(run, gains=Gains.default()),
        replace(run, trajectory=replace(run.trajectory, z=run.trajectory.z + 0.01)),
        replace(run, spec=replace(run.spec, name="other")),
    ]
    keys = {c.key(code) for c in changed} | {key, run.key(code + "x")}
    assert len(keys) == len(changed) + 2


def test_the_code_version_covers_what_a_run_imports_and_the_c_libraries(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    closure = source_closure()
    for needed in ("hmodquad.sim.runner", "hmodquad.sim.cworld", "hmodquad.sim.world", "hmodquad.sim.transport",
                   "hmodquad.commander", "hmodquad.protocol", "hmodquad._native", "hmodquad.control"):  # fmt: skip
        assert needed in closure, needed
    for driver in ("hmodquad.cli", "hmodquad.sim.sweep", "hmodquad.sim.sweep_report", "hmodquad.sim.campaign", "hmodquad.sim.report"):
        assert driver not in closure, driver  # editing the driver, plots or CLI keeps the cache
    # a different core library (same name, other bytes) is other code
    core = Path(campaign_run.N.library_path())
    fake = tmp_path / core.name
    fake.write_bytes(core.read_bytes() + b"\0")
    (tmp_path / "libhmodquad_sim.so").write_bytes(core.with_name("libhmodquad_sim.so").read_bytes())
    before = code_version()
    monkeypatch.setattr(campaign_run.N, "library_path", lambda: fake)
    campaign_run.code_version.cache_clear()
    try:
        assert code_version() != before
    finally:
        monkeypatch.undo()
        campaign_run.code_version.cache_clear()
    assert code_version() == before


def test_workers_with_other_code_are_refused_before_any_run() -> None:
    class FakeClient:
        def __init__(self, versions: dict) -> None:
            self.versions = versions

        def run(self, fn: object) -> dict:
            if isinstance(self.versions, Exception):
                raise self.versions
            return self.versions

    assert _check_workers(FakeClient({"tcp://a": "v1", "tcp://b": "v1"}), "v1") == 2
    with pytest.raises(SweepError, match="worker tcp://b runs hmodquad code v2, this client v1"):
        _check_workers(FakeClient({"tcp://a": "v1", "tcp://b": "v2"}), "v1")
    with pytest.raises(SweepError, match="cannot compute hmodquad's code version .ModuleNotFoundError"):
        _check_workers(FakeClient(ModuleNotFoundError("No module named 'hmodquad'")), "v1")


def test_a_damaged_cache_entry_is_flown_again(tmp_path: Path) -> None:
    cache = Cache(tmp_path)
    cache.put("ab" * 32, {"status": "ok", "metrics": {"pos_rmse_m": 1.0}})
    assert cache.get("ab" * 32)["metrics"] == {"pos_rmse_m": 1.0}
    assert not list(tmp_path.glob("*/.*.tmp"))  # written whole, then renamed
    cache.path("ab" * 32).write_text('{"status": "ok", "metr')  # a torn write, a full disk
    assert cache.get("ab" * 32) is None
    cache.path("cd" * 32).parent.mkdir(parents=True, exist_ok=True)
    cache.path("cd" * 32).write_text(json.dumps({"key": "ef" * 32, "status": "ok"}))  # a file under the wrong name
    assert cache.get("cd" * 32) is None


# ---- campaigns on Dask ----


def _alive(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().split(")")[-1].split()[0] != "Z"
    except OSError:
        return False


def _ctrl_c(proc: subprocess.Popen[str]) -> str:
    """Ctrl-C as a terminal sends it (SIGINT to the whole process group, workers too) to a campaign still
    running, then its stderr; one that does not stop within 60 s is killed (a test never leaves it behind)."""
    try:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGINT)
        return proc.communicate(timeout=60)[1]
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def _assert_gone(children: set[int]) -> None:
    deadline = time.monotonic() + 20
    while any(_alive(c) for c in children) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not [c for c in children if _alive(c)], "worker processes outlived the interrupted campaign"


def test_an_interrupted_campaign_resumes_without_flying_again_what_it_has(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Interrupted (Ctrl-C: SIGINT to its process group) after its first result, a campaign keeps what it flew, leaves no worker behind,
    and the same command flies only the rest; a third time flies nothing. A run that raised is a row
    with its error; the worst run's replay command gives its metrics exactly."""
    runs = 24  # about 1.5 s of runs after the first: under load the interrupt once came after all 6 had finished
    path = write(tmp_path, SMALL.format(runs=runs))
    out, cache_dir = tmp_path / "out", tmp_path / "out" / "cache"
    cmd = [str(VENV_BIN / "hmodquad"), "sweep", str(path), "--out", str(out), "--workers", "1"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        deadline = time.monotonic() + 120
        while not list(cache_dir.glob("*/*.json")) and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.05)
        children = descendants(proc.pid)
        assert proc.poll() is None, "the campaign finished before it could be interrupted"
    finally:
        err = _ctrl_c(proc)
    assert proc.returncode == 130, err
    assert "the same command resumes" in err and "Traceback" not in err, err
    _assert_gone(children)
    kept = cache_entries(cache_dir)
    assert 1 <= len(kept) < runs

    code, summary, _ = sweep(capsys, str(path), "--out", str(out), "--workers", "1")
    assert code == 0
    assert (summary["cached"], summary["executed"], summary["runs"]) == (len(kept), runs - len(kept), runs)
    after = cache_entries(cache_dir)
    assert len(after) == runs and all(after[name] == kept[name] for name in kept)  # nothing it had was rewritten

    code, again, _ = sweep(capsys, str(path), "--out", str(out))
    assert code == 0 and (again["cached"], again["executed"]) == (runs, 0)
    assert cache_entries(cache_dir) == after

    table = pd.read_parquet(out / "runs.parquet")
    csv = pd.read_csv(out / "runs.csv")
    assert list(csv["run"]) == list(table["run"]) == list(range(runs))
    for column in ("seed", "rotor_thrust_error", "mass_error", "ki", "radio_loss", *DETERMINISTIC):
        pd.testing.assert_series_equal(csv[column], table[column], check_dtype=False)  # the CSV holds every digit
    failed = table[table["status"] != "ok"]
    assert set(failed["radio_loss"]) == {1.0} and len(failed) == summary["failed"] >= 1
    assert all(failed["error"].str.contains("CommanderError: module 1 .*configure", regex=True))
    ok = table[table["status"] == "ok"]
    assert len(ok) >= 1 and set(ok["radio_loss"]) == {0.01} and ok["pos_rmse_m"].notna().all()
    for name in ("distributions.png", "sensitivity.png", "scatter.png", "report.md", "summary.json"):
        assert (out / name).stat().st_size > 0, name
    report = (out / "report.md").read_text()
    assert "## The worst runs by pos_rmse_m" in report and "## Failed runs" in report

    worst = ok.sort_values("pos_rmse_m").iloc[-1]
    argv = __import__("shlex").split(worst["replay"])
    assert main([*argv[1:], "--json"]) == 0
    replayed = json.loads(capsys.readouterr().out)
    for m in DETERMINISTIC:
        assert replayed[m] == worst[m], m  # the same run, bit for bit
    # a failed run's replay fails the same way
    argv = __import__("shlex").split(failed.iloc[0]["replay"])
    assert main(argv[1:]) == 2
    assert failed.iloc[0]["error"].split(": ", 1)[1] in capsys.readouterr().err
    # --retry-errors flies the failed runs again, and only those
    code, retried, _ = sweep(capsys, str(path), "--out", str(out), "--workers", "1", "--retry-errors")
    assert code == 0 and (retried["executed"], retried["cached"], retried["failed"]) == (len(failed), runs - len(failed), len(failed))


def _workers(pid: int) -> set[int]:
    """The descendants of pid that multiprocessing spawned (Dask's worker processes)."""
    found = set()
    for child in descendants(pid):
        try:
            if b"multiprocessing" in Path(f"/proc/{child}/cmdline").read_bytes():
                found.add(child)
        except OSError:
            continue
    return found


@pytest.mark.parametrize("after_s", [0.0, 0.4])
def test_ctrl_c_while_the_local_cluster_starts_is_one_line(tmp_path: Path, after_s: float) -> None:
    """Ctrl-C (SIGINT to the process group) while the workers are still starting (importing): the client
    says the campaign stopped and that the same command resumes; no worker and no Dask exit hook prints a
    traceback (each did: a worker interrupted in its imports, a cluster closed from inside its start),
    and no process is left."""
    path = write(tmp_path, SMALL.format(runs=4))
    cmd = [str(VENV_BIN / "hmodquad"), "sweep", str(path), "--out", str(tmp_path / "out"), "--workers", "2"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        deadline = time.monotonic() + 60
        while not _workers(proc.pid) and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.01)  # a worker process spawned (not a passing child, e.g. an import's ldconfig)
        time.sleep(after_s)
        children = descendants(proc.pid)
        assert children and proc.poll() is None and not list((tmp_path / "out" / "cache").glob("*/*.json"))
    finally:
        err = _ctrl_c(proc)
    assert proc.returncode == 130, err
    lines = [line for line in err.splitlines() if line.strip()]
    assert "Traceback" not in err and "Error" not in err, err
    assert lines and lines[-1].startswith("hmodquad: ") and "resumes" in lines[-1], err
    _assert_gone(children)


def test_a_campaign_runs_on_a_separately_started_scheduler(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A Dask scheduler and a worker, each its own process on 127.0.0.1, as a lab's cluster would be."""
    scheduler_file = tmp_path / "scheduler.json"
    common = ["--no-dashboard", "--scheduler-file", str(scheduler_file)]
    logs = tmp_path / "logs"
    logs.mkdir()
    procs = [subprocess.Popen([str(VENV_BIN / "dask"), "scheduler", "--host", "127.0.0.1", "--port", "0", *common],
                              stdout=subprocess.DEVNULL, stderr=(logs / "scheduler.log").open("w"))]  # fmt: skip
    try:
        deadline = time.monotonic() + 60
        address = ""
        while not address and time.monotonic() < deadline:  # the scheduler writes the file: it may be there, empty
            try:
                address = json.loads(scheduler_file.read_text())["address"]
            except (OSError, ValueError, KeyError):
                time.sleep(0.1)
        assert address.startswith("tcp://127.0.0.1:")
        procs.append(subprocess.Popen([str(VENV_BIN / "dask"), "worker", "--host", "127.0.0.1", "--nworkers", "1",
                                       "--nthreads", "1", *common], stdout=subprocess.DEVNULL,
                                      stderr=(logs / "worker.log").open("w")))  # fmt: skip
        path = write(tmp_path, SMALL.format(runs=3))
        code, summary, err = sweep(capsys, str(path), "--out", str(tmp_path / "out"), "--scheduler", address)
        assert code == 0, err
        assert (summary["executed"], summary["cached"], summary["workers"]) == (3, 0, 1)
        table = pd.read_parquet(tmp_path / "out" / "runs.parquet")
        worker_pids = {int(w.rsplit(":", 1)[1]) for w in table["worker"]}
        assert len(worker_pids) == 1 and worker_pids.pop() in descendants(procs[1].pid)  # flown by that worker
        assert (table["status"] == "ok").sum() + (table["status"] == "error").sum() == 3
    finally:
        for p in reversed(procs):
            p.send_signal(signal.SIGINT)
        for p in procs:
            try:
                p.wait(timeout=30)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


def test_an_unreachable_scheduler_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch) -> None:
    import socket

    from hmodquad.sim import sweep as sweep_module

    monkeypatch.setattr(sweep_module, "CONNECT_TIMEOUT_S", 2.0)  # refused at once; Dask retries until then

    path = write(tmp_path, SMALL.format(runs=1))
    with socket.socket() as s:  # a port nobody listens on once closed
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    code = main(["sweep", str(path), "--out", str(tmp_path / "out"), "--scheduler", f"tcp://127.0.0.1:{port}"])
    err = capsys.readouterr().err
    assert code == 2 and f"--scheduler tcp://127.0.0.1:{port}: cannot connect" in err, err


def test_identical_runs_are_flown_once(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """All of a campaign's runs with one key (seed and world fixed): one flight fills every row."""
    path = write(tmp_path, "flights: [helix4]\nduration: 1.5\nruns: 3\nset: {seed: 4}\nimperfections: ideal\n")
    code, summary, err = sweep(capsys, str(path), "--out", str(tmp_path / "out"), "--workers", "1")
    assert code == 0, err
    assert (summary["runs"], summary["executed"]) == (3, 1)
    table = pd.read_parquet(tmp_path / "out" / "runs.parquet")
    assert table["key"].nunique() == 1 and table["pos_rmse_m"].nunique() == 1 and (table["status"] == "ok").all()
    assert not math.isnan(table["pos_rmse_m"].iloc[0])


def test_the_campaign_files_in_campaigns_are_valid() -> None:
    files = sorted((Path(__file__).resolve().parent.parent / "campaigns").glob("*.yaml"))
    assert files, "no campaign file in campaigns/"
    for f in files:
        c = load_campaign(f)
        assert c.plan() and c.runs >= 1


def test_run_spec_fields_are_all_in_the_key_or_named_as_not() -> None:
    """A field added to RunSpec must be decided: in identity() (it changes the result) or not."""
    not_identity = {"index", "flight", "values", "replay", "varied"}
    run = _campaign({}, runs=1).plan()[0]
    identity = run.identity()
    names = set(asdict(run))
    assert names - not_identity == {"spec", "trajectory", "duration_s", "seed", "imperfections", "gains"}
    assert set(identity) == {"structure", "trajectory", "duration_s", "seed", "imperfections", "gains"}


def test_one_at_a_time_runs_draw_one_quantity_each_in_balanced_cells() -> None:
    vary = {"mass_error": {"uniform": [0, 0.1]}, "com_offset_m": {"uniform": [0, 0.005]}, "kp_z": {"uniform": [6, 10]},
            "ki": {"choice": [0, 3]}}  # fmt: skip
    c = _campaign(vary, runs=48, design="one-at-a-time", group_by=["ki"], set={"inertia_error": 0.1})
    plan = c.plan()
    assert len(c.cells) == 2 * 2 * 3  # flights x ki values x the quantities drawn alone
    cells = pd.DataFrame([{"flight": r.flight, "ki": r.values["ki"], "varied": r.varied} for r in plan])
    assert (cells.value_counts() == 4).all() and len(cells.value_counts()) == 12  # 48 runs, 4 per cell
    base = Imperfections()
    for r in plan:
        assert r.imperfections.inertia_error == 0.1  # set: holds in every run
        for q in ("mass_error", "com_offset_m"):
            if r.varied != q:
                assert getattr(r.imperfections, q) == getattr(base, q) == r.values[q]  # at its baseline
        assert (r.gains is not None and r.gains.ki == (r.values["ki"],) * 3) or r.values["ki"] == 0
        if r.varied == "kp_z":
            assert r.gains.kp[2] == r.values["kp_z"] and 6 <= r.values["kp_z"] <= 10
        else:
            assert r.values["kp_z"] == Gains.default().kp[2] and "kp_z" not in r.replay
    drawn = [r.values["mass_error"] for r in plan if r.varied == "mass_error"]
    assert len(set(drawn)) == len(drawn)  # each run its own draw


def test_bad_design_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = write(tmp_path, "flights: [helix4]\nruns: 2\ndesign: grid\n")
    assert main(["sweep", str(path)]) == 2
    assert "design: expected random or one-at-a-time" in capsys.readouterr().err


def test_the_bridge_takes_set_too(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["bridge", "rect6", "--set", "mass_eror=0.1", "--duration", "0.1"]) == 2
    assert "--set unknown setting 'mass_eror'" in capsys.readouterr().err


def test_progress_is_a_bar_on_a_terminal_and_plain_lines_otherwise() -> None:
    import io

    from hmodquad.sim.sweep import Progress, ProgressBar

    class Terminal(io.StringIO):
        def isatty(self) -> bool:
            return True

    tty, pipe = Terminal(), io.StringIO()
    bars = [ProgressBar("sweep t", tty), ProgressBar("sweep t", pipe)]
    p = Progress(total=100, cached=10)
    for done in range(91):
        p.done, p.failed = done, done // 30
        for bar in bars:
            bar(p)
    lines = pipe.getvalue().splitlines()
    assert 10 <= len(lines) <= 12  # one a tenth (and the first), not one a run
    assert lines[-1].startswith("sweep t: 100/100 runs (10 cached, 3 failed)")
    assert tty.getvalue().count("\r") == 91 and "[" + "#" * 30 + "]" in tty.getvalue()


def test_ctrl_c_while_the_table_is_written_says_the_same_command_resumes(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                                        monkeypatch: pytest.MonkeyPatch) -> None:  # fmt: skip
    """A Ctrl-C after the last run (the cluster closing, the table and plots being written) left the bare
    "interrupted (Ctrl-C)" of any command; every run is in the cache, and the message says so."""
    from hmodquad.sim import sweep_report

    def interrupted(*_a, **_k):
        raise KeyboardInterrupt

    monkeypatch.setattr(sweep_report, "write_outputs", interrupted)
    path = write(tmp_path, SMALL.format(runs=2))
    code = main(["sweep", str(path), "--out", str(tmp_path / "out"), "--workers", "1"])
    err = capsys.readouterr().err
    assert code == 130, err
    assert (f"hmodquad: sweep small: interrupted: 2 of 2 runs are in the cache {tmp_path / 'out' / 'cache'}; the same "
            "command resumes (the table and plots were being written)") in err, err  # fmt: skip


def _sigint_disposition(queue: object) -> None:  # in a spawned process
    queue.put(str(signal.getsignal(signal.SIGINT)))  # type: ignore[attr-defined]


def test_processes_spawned_for_the_local_cluster_start_with_ctrl_c_ignored(monkeypatch: pytest.MonkeyPatch) -> None:
    """Inside ctrl_c_reaches_only_the_client a spawned process starts with SIGINT ignored; multiprocessing's
    executable is put back after; where the wrapper cannot be executed (a noexec temporary folder) nothing
    is changed."""
    import multiprocessing
    import multiprocessing.spawn

    from hmodquad.sim import sweep_worker

    def disposition() -> str:
        ctx = multiprocessing.get_context("spawn")
        queue = ctx.Queue()
        p = ctx.Process(target=_sigint_disposition, args=(queue,))
        p.start()
        try:
            return queue.get(timeout=60)
        finally:
            p.join(timeout=60)

    before = multiprocessing.spawn.get_executable()
    assert disposition() == str(signal.default_int_handler)
    with sweep_worker.ctrl_c_reaches_only_the_client():
        assert multiprocessing.spawn.get_executable() != before
        assert disposition() == str(signal.SIG_IGN)
    assert multiprocessing.spawn.get_executable() == before
    monkeypatch.setattr(sweep_worker.os, "access", lambda *_: False)
    with sweep_worker.ctrl_c_reaches_only_the_client():
        assert multiprocessing.spawn.get_executable() == before


def test_a_ctrl_c_held_through_the_local_clusters_start_closes_that_cluster(monkeypatch: pytest.MonkeyPatch) -> None:
    """The Ctrl-C the cluster's start held is raised where the hold ends (pthread_sigmask runs the handler
    before it returns): there, the cluster it interrupted is closed, not left to Dask's exit hook."""
    import threading

    import distributed

    from hmodquad.sim import sweep

    made: list[distributed.LocalCluster] = []

    class InterruptedInItsStart(distributed.LocalCluster):  # type: ignore[misc]
        def __init__(self, *args: object, **kwargs: object) -> None:
            super().__init__(*args, **kwargs)
            made.append(self)
            signal.pthread_kill(threading.main_thread().ident, signal.SIGINT)  # type: ignore[arg-type]

    monkeypatch.setattr(distributed, "LocalCluster", InterruptedInItsStart)
    try:
        with pytest.raises(KeyboardInterrupt), sweep.dask_client(1, None):
            pytest.fail("the held Ctrl-C is raised before the client is handed out")
        assert made and made[0].status.name == "closed"
    finally:
        for cluster in made:
            cluster.close()


def test_a_drawn_gain_set_the_core_refuses_is_one_line_naming_the_run(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """kiR_z drawn at 500 (its loop's bound with the default gains is 400): refused with the campaign, exit 2,
    before any cluster starts (it was a traceback from inside the plan)."""
    path = write(tmp_path, "flights: [helix4]\nruns: 4\nduration: 2\nvary:\n  kiR_z: {choice: [0, 500]}\n")
    assert main(["sweep", str(path), "--out", str(tmp_path / "out"), "--workers", "1"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    assert "vary: run " in err and "kiR_z = 500 must be below kR_z x kw_z = 400" in err, err
    assert not (tmp_path / "out" / "cache").exists()
