"""Review s23: fly's near-floor cut (CUT_BELOW_M) decided on one motion-capture pose."""

from __future__ import annotations

import numpy as np
from test_lone_failsafe import _Session


class _GlitchSession(_Session):
    """_Session whose motion capture reports the structure on the floor (z = 0, a swapped marker, a system
    that reports the origin while the body is occluded) for `glitch_s` from the fault on."""

    def __init__(self, fault_s: float, glitch_s: float, seed: int = 1, glitch_after_s: float = 0.0) -> None:
        super().__init__(fault_s=fault_s, seed=seed)
        self.glitch_s, self.glitch_after_s = glitch_s, glitch_after_s
        poses = self.poses
        world = self.world
        session = self

        def take(now_us: int) -> None:
            if poses.during is not None:
                poses.during(now_us)
            pose = world.mocap(now_us)
            if pose is not None and pose.t_us != poses._last_t_us:
                poses._last_t_us = pose.t_us
                pos = np.array(pose.pos, dtype=float)
                since = now_us - session.fault_us - session.glitch_after_s * 1e6 if session.fault_us is not None else -1
                if 0 <= since < session.glitch_s * 1e6:
                    pos[2] = 0.0
                poses.push(pos, pose.quat)

        poses._take = take  # type: ignore[method-assign]


def test_a_mocap_glitch_at_the_failure_does_not_cut_the_motors_in_the_air() -> None:
    """Module 1 fails safe 2 s in, 0.81 m up (tests/test_lone_failsafe's in-the-air case: the others land at
    once); 60-80 ms later, as fly's loop judges it, the motion capture reports z = 0 for 20 ms (two frames).
    fly decided the cut on the newest pose alone: `motors cut 0 cm above where it took off`, every module's
    motors off 0.81 m up."""
    for after_s in (0.06, 0.07):
        s = _GlitchSession(fault_s=2.0, glitch_s=0.02, glitch_after_s=after_s)
        report = s.fly()
        assert report.outcome == "module 1 (m1) went to failsafe (clock not synchronised)", (after_s, report.outcome)


def test_low_for_the_whole_window_still_cuts() -> None:
    """The cut's own case stays: tests/test_lone_failsafe's failure 2 cm up, every pose of the window low."""
    s = _GlitchSession(fault_s=0.4, glitch_s=0.0)
    report = s.fly()
    assert "motors cut" in report.outcome, report.outcome
