"""The Makefile's guards: the firmware check must be able to fail, the benchmark must print its JSON."""

import json
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
ARM_CC = shutil.which("arm-none-eabi-gcc")
ARM_FLAGS = ["-mcpu=cortex-m4", "-mthumb", "-mfloat-abi=hard", "-mfpu=fpv4-sp-d16", "-Os", "-c"]


def compile_arm(tmp_path: Path, source: str) -> Path:
    c = tmp_path / "probe.c"
    c.write_text(source)
    obj = tmp_path / "probe.o"
    subprocess.run([ARM_CC, *ARM_FLAGS, "-o", str(obj), str(c)], check=True)  # type: ignore[list-item]
    return obj


@pytest.mark.skipif(ARM_CC is None, reason="arm-none-eabi-gcc missing: `make firmware-check` installs it")
@pytest.mark.parametrize(
    ("source", "complaint"),
    [
        ("double twice(float x) { return x * 2.5; }\n", "double precision"),
        ("#include <stdlib.h>\nvoid *grab(void) { return malloc(8); }\n", "heap"),
    ],
)
def test_firmware_check_rejects_doubles_and_heap(tmp_path: Path, source: str, complaint: str) -> None:
    obj = compile_arm(tmp_path, source)
    proc = subprocess.run([str(ROOT / "firmware/check-objects.sh"), str(obj)], capture_output=True, text=True)
    assert proc.returncode != 0
    assert complaint in proc.stdout


@pytest.mark.skipif(ARM_CC is None, reason="arm-none-eabi-gcc missing: `make firmware-check` installs it")
def test_firmware_check_accepts_single_precision(tmp_path: Path) -> None:
    obj = compile_arm(tmp_path, "#include <math.h>\nfloat f(float x) { return sqrtf(x) * 2.5f; }\n")
    proc = subprocess.run([str(ROOT / "firmware/check-objects.sh"), str(obj)], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stdout


def test_bench_prints_every_case_as_json() -> None:
    proc = subprocess.run(
        ["make", "-s", "bench", "BENCH_ARGS=--quick"], cwd=ROOT, capture_output=True, text=True, check=True
    )
    report = json.loads(proc.stdout)
    clock = report["clock_sync"]["cases"]
    assert {(c["beacons"], c["sync_s"]) for c in clock} == {(b, s) for b in ("broadcast", "unicast") for s in (2.0, 4.0)}
    assert all(c["inter_module_skew_us"]["p99"] >= 0 and c["host_offset_us"]["max"] >= 0 for c in clock)
    assert {c["experiment"] for c in report["simulator"]["cases"]} == {"helix4", "rect5", "rect6"}
    assert all(c["realtime_factor"] > 0 for c in report["simulator"]["cases"])
    speed = report["simulator_speed"]["cases"]
    assert set(speed) == {"rect6", "one_module"}
    for case in speed.values():
        for streams in ("c", "python"):
            assert case[streams]["session_realtime_factor"] > 0 and case[streams]["session_cpu_realtime_factor"] > 0
            assert case[streams]["load_average_1min"] >= 0
        # the loop alone is at least as fast as the whole session it is part of
        assert case["c"]["loop_cpu_ceiling_session"] >= case["c"]["session_cpu_realtime_factor"]
        # every step of every module timed: 500 Hz for the whole simulated session
        assert case["c"]["module_steps"] >= 500 * case["c"]["session_simulated_s"] * (4 if case is speed["rect6"] else 1) - 4
        assert case["c"]["module_steps_s"] > 0 and case["c"]["module_packets"] > 0 and 0 < case["c"]["modules_share_of_loop_cpu"]
        # the modules' own code is part of the session: its ceiling is above the whole session's
        assert case["c"]["modules_ceiling_session"] > case["c"]["session_cpu_realtime_factor"]
    can = report["can_vs_radio"]
    assert can["can"]["clock_skew_p99_us"]["max"] >= 0 and can["radio"]["clock_skew_p99_us"]["max"] >= 0
    assert 0 < can["can"]["can_host_to_module_p50_us"] <= can["can"]["can_host_to_module_p99_us"]
    flights = report["actuators"]["cases"]
    assert {(c["battery"].startswith("LiPo"), c["ki"]) for c in flights} == {(b, k) for b in (False, True) for k in (0.0, 3.0)}
    assert all(c["pos_rmse_m"] > 0 and c["vbat_start_v"] > 0 for c in flights)
    bridge = report["bridge"]
    for case in ("idle_rect6", "serving_a_flight_rect6"):
        assert bridge[case]["late_p99_us"] >= bridge[case]["late_p50_us"] >= 0 and bridge[case]["headroom"] > 1
    assert bridge["flight"]["outcome"] == "landed", bridge["flight"]
    campaign = report["campaign"]["cases"]
    assert [c["workers"] for c in campaign] == [1, 2]
    assert all(c["runs_per_s"] > 0 and c["failed"] == 0 and c["run_wall_s_mean"] > 0 for c in campaign)
    eight = {c["case"]: c["runs"] for c in report["eight_modules"]["simulator"]}
    assert eight["broadcast, 1 radio"][0]["pos_rmse_m"] < 0.03 and "refused" in eight["unicast, 1 radio"][0], eight
    m4 = report["cortex_m4"]
    if "skipped" not in m4:  # qemu-system-arm present
        assert m4["flying"] and 0 < m4["module_step_mean"] <= m4["module_step_max"]
    core = report["core"]
    assert set(core["packet_ns"]) == {"sync_beacon", "mocap", "status_request", "unknown_type"}
    assert core["module_step_ns"] > 0, "the benchmarked module reached flying"
    cases = {(c["dof"], c["modules"]): c for c in core["cases"]}
    assert set(cases) == {(d, n) for d in (4, 5, 6) for n in (1, 2, 4, 8)}
    for (dof, n), c in cases.items():
        if n == 1 and dof > 4:
            assert c["control_module_ns"] is None and "rank(A) <= 4" in c["note"]
        else:
            assert c["control_structure_ns"] > 0 and c["control_module_ns"] > 0 and c["configure_us"] > 0


def test_demo_flies_the_three_experiments_and_prints_the_table(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    from hmodquad import demo

    import functools

    monkeypatch.setattr(demo, "EXPERIMENTS", (("helix4", 0.0, 2.0), ("rect5", -5.0, 2.0), ("rect6", 0.0, 2.0)))
    monkeypatch.setattr(demo, "bridge_demo", functools.partial(demo.bridge_demo, seconds=3.0))
    assert demo.main(str(tmp_path)) == 0
    out = capsys.readouterr().out
    for title, folder in (("helix4", "helix4"), ("rect5 pitch -5 deg", "rect5_pitch-5"), ("rect6", "rect6")):
        assert any(line.startswith(title) and "mm" in line for line in out.splitlines())
        assert (tmp_path / folder / "attitude.png").exists() and (tmp_path / folder / "log.csv").exists()
    assert "landed: position RMSE" in out  # the same rect6, flown through the bridge by hmodquad fly
    assert (tmp_path / "bridge_rect6" / "flight" / "flight.csv").exists()
    assert (tmp_path / "bridge_rect6" / "bridge" / "log.csv").exists()


def _stack_depth(tmp_path: Path, source: str, *limits: str) -> subprocess.CompletedProcess[str]:
    c = tmp_path / "probe.c"
    c.write_text(source)
    subprocess.run([ARM_CC, *ARM_FLAGS, "-fcallgraph-info=su", "-o", str(tmp_path / "probe.o"), str(c)], check=True,
                   cwd=tmp_path)  # type: ignore[list-item]  # fmt: skip
    args = [arg for limit in limits for arg in ("--limit", limit)]
    return subprocess.run(["python3", str(ROOT / "firmware/stack_depth.py"), *args, str(tmp_path / "probe.ci")],
                          capture_output=True, text=True)  # fmt: skip


CHAIN = """
__attribute__((noinline)) static float leaf(volatile float *v) { volatile float big[64]; big[3] = *v; return big[3]; }
__attribute__((noinline)) static float middle(volatile float *v) { volatile float mid[16]; mid[1] = leaf(v); return mid[1]; }
float entry(float x) { volatile float v = x; return middle(&v) + leaf(&v); }
"""


@pytest.mark.skipif(ARM_CC is None, reason="arm-none-eabi-gcc missing: `make firmware-check` installs it")
def test_stack_depth_sums_the_deepest_path_and_fails_above_its_limit(tmp_path: Path) -> None:
    ok = _stack_depth(tmp_path, CHAIN, "entry=4096")
    assert ok.returncode == 0, ok.stderr
    depth = int(ok.stdout.split("entry: ")[1].split()[0])
    assert depth >= 4 * (64 + 16)  # leaf's and middle's arrays, one above the other
    assert "entry > middle > leaf" in ok.stdout
    too_deep = _stack_depth(tmp_path, CHAIN, f"entry={depth - 1}")
    assert too_deep.returncode == 1 and "TOO DEEP" in too_deep.stdout


@pytest.mark.skipif(ARM_CC is None, reason="arm-none-eabi-gcc missing: `make firmware-check` installs it")
def test_stack_depth_refuses_to_bound_recursion(tmp_path: Path) -> None:
    source = "int f(int n) { volatile int a[8]; a[0] = n; return n > 0 ? f(n - 1) + a[0] : 0; }\n"
    proc = _stack_depth(tmp_path, source, "f=100000")
    assert proc.returncode == 1 and "recursion" in proc.stdout


def test_the_core_takes_sines_and_cosines_only_of_wrapped_angles() -> None:
    """The stack bound leaves out newlib's large-argument trig path: nothing may bypass hmq_wrap_pi()."""
    import re

    core = ROOT / "firmware" / "core"
    for path in [*core.glob("*.c"), *core.glob("*.h")]:
        text = re.sub(r"/\*.*?\*/", "", path.read_text(), flags=re.S)
        raw = re.findall(r"(?<![\w])(sinf|cosf|tanf|sincosf)\s*\(", text)
        if path.name == "hmq_math.h":
            assert raw == ["sinf", "cosf"], raw  # inside hmq_sinf and hmq_cosf, after hmq_wrap_pi
        else:
            assert not raw, f"{path.name} calls {raw} directly: use hmq_sinf / hmq_cosf"


def test_wrap_pi_keeps_angles_and_reduces_the_rest(tmp_path: Path) -> None:
    import numpy as np

    probe = tmp_path / "wrap.c"
    probe.write_text(
        '#include <stdio.h>\n#include "hmq_math.h"\n'
        "int main(void) { float a; while (scanf(\"%f\", &a) == 1) printf(\"%.9g\\n\", (double)hmq_wrap_pi(a)); return 0; }\n"
    )
    exe = tmp_path / "wrap"
    subprocess.run(["cc", "-std=gnu11", "-O2", f"-I{ROOT / 'firmware/core'}", "-o", str(exe), str(probe), "-lm"], check=True)
    # 3 pi and 5 pi in float32 reduce to a hair beyond -pi: +-pi, never 0 (cos would flip sign)
    angles = np.array([0.0, 1.0, -3.1, 3.14159, 4.0, -4.0, 7.5, 3 * np.pi, -3 * np.pi, 5 * np.pi, 250.0, -1234.5, 1e5,
                       3e7, 1e30, float("nan")], dtype=np.float32)  # fmt: skip
    out = subprocess.run([str(exe)], input="\n".join(repr(float(a)) for a in angles), capture_output=True, text=True, check=True)
    got = np.array([float(v) for v in out.stdout.split()])
    for a, g in zip(angles.astype(np.float64), got):
        if np.isnan(a):
            assert np.isnan(g)
            continue
        assert -float(np.float32(np.pi)) <= g <= float(np.float32(np.pi))  # HMQ_PI, float32
        if abs(a) <= np.pi:
            assert abs(g - a) <= 1e-7 * abs(a)  # untouched (to the printed digits)
        elif abs(a) < 1e6:
            assert abs(np.sin(g) - np.sin(a)) < 1e-3 * max(1.0, abs(a) / 100)  # the same angle, to float32's precision
            assert abs(np.cos(g) - np.cos(a)) < 1e-3 * max(1.0, abs(a) / 100)
        elif abs(a) > 1e7:
            assert g == 0.0
