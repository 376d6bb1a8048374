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
    bridge = report["bridge"]
    for case in ("idle_rect6", "serving_a_flight_rect6"):
        assert bridge[case]["late_p99_us"] >= bridge[case]["late_p50_us"] >= 0 and bridge[case]["headroom"] > 1
    assert bridge["flight"]["outcome"] == "landed", bridge["flight"]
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

    monkeypatch.setattr(demo, "EXPERIMENTS", (("helix4", 0.0, 2.0), ("rect5", -5.0, 2.0), ("rect6", 0.0, 2.0)))
    assert demo.main(str(tmp_path)) == 0
    out = capsys.readouterr().out
    for title, folder in (("helix4", "helix4"), ("rect5 pitch -5 deg", "rect5_pitch-5"), ("rect6", "rect6")):
        assert any(line.startswith(title) and "mm" in line for line in out.splitlines())
        assert (tmp_path / folder / "attitude.png").exists() and (tmp_path / folder / "log.csv").exists()
