"""The supervisor's tumble check against a program's attitude envelope (host/tumble.py), and fly setting it."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from hmodquad import tumble
from hmodquad.fly import _set_tumble_check
from hmodquad.presets import preset_structure
from hmodquad.structure import build
from hmodquad.trajectory import Trajectory

RECT6 = build(preset_structure("rect6"))  # 6 DOF, F = S
HELIX4 = build(preset_structure("helix4"))  # 4 DOF, F pitched 10 deg in S


@given(st.floats(-80, 80), st.floats(-80, 80), st.floats(-180, 180))
def test_6dof_at_rest_reads_cos_roll_cos_pitch(roll_deg: float, pitch_deg: float, yaw_deg: float) -> None:
    """Still, the accelerometer reads g along world z: its z_S component is cos(pitch) cos(roll), whatever the yaw."""
    r, p, y = np.radians([roll_deg, pitch_deg, yaw_deg])
    ref = Trajectory(kind="hover", z=1.0, yaw=float(y), pitch=float(p), roll=float(r)).evaluate(5.0)
    assert tumble.specific_force_z_g(RECT6, ref) == pytest.approx(math.cos(p) * math.cos(r), abs=1e-5)


def test_4dof_reads_the_thrust_along_z_F_projected_on_z_S() -> None:
    ref = Trajectory(kind="hover", z=1.0).evaluate(1.0)
    assert tumble.specific_force_z_g(HELIX4, ref) == pytest.approx(math.cos(math.radians(10.0)), abs=1e-5)


@pytest.mark.parametrize(("roll_deg", "enable"), [(0.0, True), (53.0, True), (54.0, False), (75.0, False)])
def test_the_check_stays_on_only_with_margin_above_the_trip_level(roll_deg: float, enable: bool) -> None:
    """0.5 g + 0.1 g margin: cos(roll) >= 0.6, i.e. up to 53.1 deg of roll held still."""
    program = [(4.0, Trajectory(kind="hover", z=1.0, roll=math.radians(roll_deg)))]
    d = tumble.decide(RECT6, program)
    assert d.enable is enable and d.min_acc_z_g == pytest.approx(math.cos(math.radians(roll_deg)), abs=1e-4)
    assert ("tumble check on" if enable else "tumble check off") in d.describe()


def test_a_hard_deceleration_counts_not_only_the_attitude() -> None:
    """Braking downward (a_z = -0.6 g) leaves 0.4 g along z_S even when level: the check would trip."""
    ref = Trajectory(kind="hover", z=1.0).evaluate(1.0)
    ref = type(ref)(ref.pos, ref.vel, np.array([0.0, 0.0, -0.6 * 9.81]))
    assert tumble.specific_force_z_g(RECT6, ref) == pytest.approx(0.4, abs=1e-6)


class _Boards:
    def __init__(self, n: int, has: bool = True, refuse: bool = False) -> None:
        self.values: dict[int, float] = {}
        self.n, self.has, self.refuse = n, has, refuse

    def has_param(self, module: int, name: str) -> bool:
        assert name == "supervisor.tmblChckEn"
        return self.has

    def set_param(self, module: int, name: str, value: float) -> float:
        from hmodquad.cflib_transport import ParamError

        if self.refuse:
            raise ParamError(f"module {module + 1}: {name} = {value:g} was refused; the module keeps 1")
        self.values[module] = value
        return value


def test_fly_sets_every_board_and_says_why() -> None:
    boards = _Boards(4)
    said: list[str] = []
    text = _set_tumble_check(preset_structure("rect6"), [(4.0, Trajectory(kind="hover", z=1.0, roll=math.radians(70)))],
                             boards, said.append)  # fmt: skip
    assert boards.values == {0: 0, 1: 0, 2: 0, 3: 0} and text.startswith("tumble check off") and said == [text]
    boards = _Boards(4)
    assert _set_tumble_check(preset_structure("rect6"), [(4.0, Trajectory(kind="hover", z=1.0))], boards, said.append)
    assert boards.values == {0: 1, 1: 1, 2: 1, 3: 1}


def test_boards_without_the_check_are_left_alone_and_a_refusal_raises() -> None:
    from hmodquad.cflib_transport import ParamError

    assert _set_tumble_check(preset_structure("rect5"), [(1.0, Trajectory(kind="hover", z=1.0))], _Boards(2, has=False),
                             print) == ""  # fmt: skip
    with pytest.raises(ParamError, match="refused"):
        _set_tumble_check(preset_structure("rect5"), [(1.0, Trajectory(kind="hover", z=1.0))], _Boards(2, refuse=True), print)


class _FakeBoards:
    """Boards with the supervisor's tumble check, on (the firmware default); every write kept."""

    def __init__(self, n: int) -> None:
        self.values = [1] * n
        self.writes: list[tuple[int, float]] = []

    def has_param(self, module: int, name: str) -> bool:
        return name == tumble.PARAM

    def set_param(self, module: int, name: str, value: float) -> float:
        self.writes.append((module, value))
        self.values[module] = int(value)
        return value


class _AbortAtSync:
    """A commander whose flight fails right after the tumble check was set: the sync raises."""

    def __init__(self, spec) -> None:  # type: ignore[no-untyped-def]
        from types import SimpleNamespace

        self.structure, self.n = spec, len(spec.modules)
        self.transport = SimpleNamespace(now_us=lambda: 0, supports_broadcast=True)
        self.statuses: dict = {}
        self.delivery: dict = {}

    def configure(self) -> None: ...
    def upload_program(self, program, check: bool = True) -> None: ...  # type: ignore[no-untyped-def]
    def sync(self, seconds: float) -> None:
        from hmodquad.commander import CommanderError

        raise CommanderError("sync", "failed (test)")

    def disarm(self, strict: bool = True) -> None: ...
    def refresh_status(self) -> None: ...
    def modes(self) -> list[str]:
        return ["synced"] * self.n

    def longest_silence_us(self, module: int) -> None:
        return None  # fly never got to the ARM: nothing watched


def test_fly_puts_the_tumble_check_back_on_when_it_ends() -> None:
    """fly turns the supervisor's check off for a steep program; when it returns (here: a flight that fails at
    the sync) every board has it on again, so the next client (cfclient, a joystick) is not left unprotected."""
    from types import SimpleNamespace

    from hmodquad.fly import FlyOptions, fly

    spec = preset_structure("rect6")
    boards = _FakeBoards(len(spec.modules))
    here = SimpleNamespace(pos=np.zeros(3))
    steep = Trajectory(kind="hover", z=1.0, roll=math.radians(60))

    class _Mocap:
        def wait_healthy(self, hz: float) -> None: ...
        def __call__(self, t_us: int):  # type: ignore[no-untyped-def]
            return here

    said: list[str] = []
    report = fly(_AbortAtSync(spec), _Mocap(), steep, FlyOptions(duration_s=2.0), params=boards,  # type: ignore[arg-type]
                 status=said.append)  # fmt: skip
    assert report.outcome == "sync: failed (test)", report.outcome
    assert report.tumble_check.startswith("tumble check off")
    assert (0, 0) in boards.writes  # fly did turn it off
    assert boards.values == [1] * len(spec.modules), boards.writes


def test_a_link_that_dies_before_the_tumble_check_is_restored_leaves_the_outcome_and_says_so() -> None:
    """The restore runs in fly's finally: a board that can no longer be written (its link died, cflib raising what it
    raises) must not replace the flight's outcome with a traceback; each board not restored is named."""
    from types import SimpleNamespace

    from hmodquad.fly import FlyOptions, fly
    from hmodquad.transport import TransportError

    spec = preset_structure("rect5")

    class _DyingBoards(_FakeBoards):
        def set_param(self, module: int, name: str, value: float) -> float:
            if value == 1:  # the restore: the link is gone by now
                raise TransportError("link to the board lost (test)")
            return super().set_param(module, name, value)

    boards = _DyingBoards(len(spec.modules))
    here = SimpleNamespace(pos=np.zeros(3))

    class _Mocap:
        def wait_healthy(self, hz: float) -> None: ...
        def __call__(self, t_us: int):  # type: ignore[no-untyped-def]
            return here

    said: list[str] = []
    steep = Trajectory(kind="hover", z=1.0, roll=math.radians(60))
    report = fly(_AbortAtSync(spec), _Mocap(), steep, FlyOptions(duration_s=2.0), params=boards,  # type: ignore[arg-type]
                 status=said.append)  # fmt: skip
    assert report.outcome == "sync: failed (test)", report.outcome
    assert [line for line in said if line.startswith("tumble check not restored")] == [
        f"tumble check not restored on module {i + 1}: link to the board lost (test)" for i in range(len(spec.modules))
    ], said
    assert "tumble check back on" not in said
