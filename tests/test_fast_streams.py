"""The commander's streams inside the C loop (sim/fast_streams.py) fly the same session as in Python, bit for bit.

Each case flies one seed both ways (run(..., streams="c") and streams="python") and compares
everything the run returns: every logged column, every metric but the wall-clock ones, the modes
the commander heard, each module's own final status, the rotor reports. The cases cover what the C
streams do and where they hand back to Python: the default imperfections (noise, dropouts, radio
loss and jitter), none at all, a rotor failure (its report, the announcement repeated until every
module acknowledges), the motion capture switched off in flight (the failsafe), one module alone,
and the CAN bus (which they cannot serve: Python streams, said so).
"""

from __future__ import annotations

import math
from dataclasses import fields

import numpy as np
import pytest

from hmodquad.presets import preset_structure, preset_trajectory
from hmodquad.sim.runner import SimResult, run
from hmodquad.sim.world import Imperfections
from hmodquad.structure import ModuleSpec, StructureSpec
from hmodquad.trajectory_spec import parse_trajectory_spec

WALL_CLOCK = {"realtime_factor", "flight_realtime_factor", "wall_s"}


def both(*args: object, **kwargs: object) -> tuple[SimResult, SimResult]:
    fast = run(*args, streams="c", **kwargs)  # type: ignore[arg-type]
    slow = run(*args, streams="python", **kwargs)  # type: ignore[arg-type]
    assert fast.streams == "c" and fast.streams_note is None
    assert slow.streams == "python"
    return fast, slow


def assert_same(fast: SimResult, slow: SimResult) -> None:
    assert fast.columns.keys() == slow.columns.keys()
    for name in fast.columns:
        assert np.array_equal(fast.columns[name], slow.columns[name]), f"column {name} differs"
    assert fast.metrics.keys() == slow.metrics.keys()
    for name, value in fast.metrics.items():
        if name not in WALL_CLOCK:
            other = slow.metrics[name]
            assert value == other or (math.isnan(value) and math.isnan(other)), f"metric {name}: {value} != {other}"
    assert fast.modes == slow.modes
    assert fast.rotor_reports == slow.rotor_reports
    assert fast.radios == slow.radios  # each simulated radio's airtime, packets, polls, retries
    assert fast.mocap_rejected == slow.mocap_rejected
    # when each packet arrived, though the C loop hands a kept STATUS to Python only at its next handback
    assert fast.silence_max_us == slow.silence_max_us and len(fast.silence_max_us) == len(fast.modules)
    for a, b in zip(fast.modules, slow.modules, strict=True):
        for f in fields(a):
            assert np.array_equal(getattr(a, f.name), getattr(b, f.name)), f"module status {f.name} differs"


@pytest.mark.parametrize("seed", [0, 7])
def test_rect6_default_imperfections_same_both_ways(seed: int) -> None:
    fast, slow = both(preset_structure("rect6"), preset_trajectory("rect6"), 3.0, seed=seed)
    assert_same(fast, slow)
    counts = fast.stream_counts
    # the C loop really sent the flight's streams: ~120 poses/s (less the dropouts), 20 beacons/s
    assert counts["poses"] > 100 * 3.0 and counts["beacons"] > 20 * 3.0
    assert counts["statuses_kept"] > 0
    print(f"seed {seed}: {len(fast.columns['t'])} steps identical; C streams {counts}")


def test_ideal_world_same_both_ways() -> None:
    fast, slow = both(preset_structure("helix4"), preset_trajectory("helix4"), 2.5, imperfections=Imperfections.ideal())
    assert_same(fast, slow)


def test_rotor_failure_report_and_announcement_same_both_ways() -> None:
    fast, slow = both(preset_structure("rect6"), preset_trajectory("rect6"), 3.0, seed=1, fail_rotors=[(1, 0, 1.5)])
    assert_same(fast, slow)
    assert any(m == 1 and bits & 1 for m, bits, _ in fast.rotor_reports), "module 2 never reported its M1"
    assert math.isfinite(fast.metrics["detect_latency_s"])
    # the announcement, repeated from Python while the loop ran the streams, reached every module
    assert all(m.failed_rotors == 1 << 4 for m in fast.modules), [m.failed_rotors for m in fast.modules]


def test_mocap_lost_in_flight_fails_safe_the_same_both_ways() -> None:
    def blind(t: float, world: object) -> None:
        if t >= 1.2:
            world.mocap_on = False  # type: ignore[attr-defined]

    fast, slow = both(preset_structure("rect6"), preset_trajectory("rect6"), 2.5, seed=2, during=blind)
    assert_same(fast, slow)
    assert all(m != "flying" for m in fast.modes), fast.modes  # every module noticed and left flight
    seeing = run(preset_structure("rect6"), preset_trajectory("rect6"), 2.5, seed=2)
    # the relay stopped with the motion capture: nothing in the last 1.3 s of the flight nor in the final
    # STATUS round (reply_timeout_s, 50 ms), where the seeing run sent 120 Hz less its 0.5 % dropouts
    missing = seeing.stream_counts["poses"] - fast.stream_counts["poses"]
    assert 0.9 * 120 * 1.3 < missing <= 120 * (1.3 + 0.05) + 2, missing


def test_one_module_same_both_ways() -> None:
    spec = StructureSpec((ModuleSpec.r_module("m1", (0.0, 0.0)),), name="one")
    fast, slow = both(spec, parse_trajectory_spec("circle:z=1,radius=0.5,period=8"), 2.5, seed=4)
    assert_same(fast, slow)


def test_can_bus_falls_back_to_python_streams_and_says_so() -> None:
    from hmodquad.sim.can_network import CanLink

    r = run(preset_structure("helix4"), preset_trajectory("helix4"), 1.5, can=CanLink(), streams="c")
    assert r.streams == "python"
    assert r.streams_note == "the transport is CanTransport, not the simulator's radio"


def test_unknown_streams_value_is_refused() -> None:
    with pytest.raises(ValueError, match="streams"):
        run(preset_structure("helix4"), preset_trajectory("helix4"), 1.5, streams="rust")


def test_cli_sim_streams_flag_flies_the_same_and_names_a_fallback(capsys: pytest.CaptureFixture[str]) -> None:
    import json

    from hmodquad.cli import main

    metrics = {}
    for streams in ("c", "python"):
        assert main(["sim", "rect6", "--duration", "1.5", "--seed", "3", "--streams", streams, "--json"]) == 0
        metrics[streams] = json.loads(capsys.readouterr().out)
    assert {k: v for k, v in metrics["c"].items() if k not in WALL_CLOCK} == {
        k: v for k, v in metrics["python"].items() if k not in WALL_CLOCK}
    assert main(["sim", "helix4", "--duration", "1.5", "--link", "can", "--json"]) == 0
    assert "note: the commander's streams ran in Python: the transport is CanTransport" in capsys.readouterr().err
    with pytest.raises(SystemExit) as e:
        main(["sim", "rect6", "--streams", "rust"])
    assert e.value.code == 2


def test_unicast_beacons_and_poses_same_both_ways() -> None:
    """Without broadcast the commander sends each beacon and pose to every module in turn (as over cflib)."""
    # two modules per radio: four would not fit 120 Hz unicast poses on one (host/streams.py's budget)
    fast, slow = both(preset_structure("rect6"), preset_trajectory("rect6"), 2.0, seed=5, broadcast=False, radios=2)
    assert_same(fast, slow)
    assert all(r.broadcasts == 0 and r.unicasts > 2 * 120 * 2.0 for r in fast.radios)


def test_two_radios_same_both_ways() -> None:
    """rect6's modules on two simulated Crazyradios: one broadcast per radio, each on its own channel."""
    fast, slow = both(preset_structure("rect6"), preset_trajectory("rect6"), 2.0, seed=8, radios=2)
    assert_same(fast, slow)
    assert [r.modules for r in fast.radios] == [[0, 1], [2, 3]] and all(r.broadcasts > 120 * 2.0 for r in fast.radios)


def test_a_pose_out_of_the_packets_range_is_not_sent_the_same_both_ways() -> None:
    """The structure is moved 40 m away in flight: its poses no longer fit the packet's int16 mm (32.767 m)."""

    def teleport(t: float, world: object) -> None:
        if 1.2 <= t < 1.25:
            world._w.pos[0] = 40.0  # type: ignore[attr-defined]

    fast, slow = both(preset_structure("helix4"), preset_trajectory("helix4"), 2.0, seed=6, during=teleport)
    assert_same(fast, slow)
    assert fast.mocap_rejected == slow.mocap_rejected > 0.9 * 120 * 0.8, fast.mocap_rejected


def test_clock_probes_in_flight_same_both_ways(monkeypatch: pytest.MonkeyPatch) -> None:
    """With probe_in_flight the loop hands back each due probe after that instant's poses and beacons."""
    from hmodquad.sim.fast_streams import SimCommander

    plan = SimCommander.plan_streams

    def plan_with_probes(self: SimCommander, probes: bool = False) -> object:
        loads = plan(self, probes=True)
        self.probe_in_flight(True)
        return loads

    quiet = run(preset_structure("rect6"), preset_trajectory("rect6"), 2.0, seed=9)
    monkeypatch.setattr(SimCommander, "plan_streams", plan_with_probes)
    fast, slow = both(preset_structure("rect6"), preset_trajectory("rect6"), 2.0, seed=9)
    assert_same(fast, slow)
    # one broadcast SYNC_REQUEST per probe period besides the poses and beacons
    assert fast.radios[0].broadcasts > quiet.radios[0].broadcasts + 10


def test_bolt_modules_on_a_sagging_battery_same_both_ways() -> None:
    """The actuator chain (motor curve, battery) is the world's, in C: the streams' move changes nothing there."""
    from dataclasses import replace
    from pathlib import Path

    from hmodquad.structure_file import load_structure_file

    spec = load_structure_file(Path(__file__).resolve().parent.parent / "examples" / "rect6-bolt.yaml")
    imp = replace(Imperfections(), battery_charge=1.0)
    fast, slow = both(spec, preset_trajectory("rect6"), 2.0, seed=10, imperfections=imp)
    assert_same(fast, slow)
    assert fast.columns["vbat1"][-1] < fast.columns["vbat1"][0]  # the pack sagged as it flew
