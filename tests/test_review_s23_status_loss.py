"""Review s23: one lost STATUS must not abort a healthy flight (fly's rest-mode rule)."""

from __future__ import annotations

import hmodquad.protocol as P
from test_lone_failsafe import _Session


def _drop_first(module: int, mode: str):
    dropped = []

    def hide(i: int, st: P.Status) -> bool:
        if i == module and P.MODES[st.mode] == mode and not dropped:
            dropped.append(st)
            return True
        return False

    return hide, dropped


def test_the_armed_status_lost_does_not_abort_the_flight() -> None:
    """Module 1's STATUS saying `armed` (the one sent at once on the mode change) is lost on the radio, a 1 %
    chance per module at the simulator's default loss: the host still holds its `synced` from before ARM,
    which the rest-mode rule took as a module stopped in flight (seeds 0, 2, 3: `module 1 (m1) went to synced;
    motors cut -0 cm above where it took off`, nothing flown)."""
    for seed in (0, 3):
        hide, dropped = _drop_first(0, "armed")
        s = _Session(fault_s=1e9, seed=seed, hide=hide)
        report = s.fly()
        assert dropped, "the STATUS was not dropped"
        assert report.outcome == "landed", (seed, report.outcome)


def test_a_module_that_disarms_itself_before_the_start_still_stops_the_flight() -> None:
    """The fix's other side: a module's own `synced` after its `armed` (it disarmed itself) is news, judged."""
    s = _Session(fault_s=1e9, seed=0)
    orig = s.commander.start

    def start(delay_s: float) -> int:
        t = orig(delay_s)
        s.world._w.boot_us[0] -= 50_000.0  # module 1's clock steps back: it leaves `armed` for rest (NOT_SYNCED)
        return t

    s.commander.start = start  # type: ignore[method-assign]
    report = s.fly()
    assert report.outcome.startswith("module 1 (m1) went to synced"), report.outcome
    assert report.flown_s < 1.0, report.flown_s

