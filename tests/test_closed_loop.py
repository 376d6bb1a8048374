"""The compiled module runtimes fly the structure's physics, driven by the commander.

Everything a board would run (clock, estimator, program, controller, mixer)
runs per module; the loopback carries every packet with latency and jitter; the
commander relays 120 Hz motion capture with 10 ms of latency. Ideal sensors.
"""

from __future__ import annotations

import random

import numpy as np
import pytest

import reference as ref
from hmodquad.commander import Commander
from hmodquad.control import Controller, State
from hmodquad.design import euler_zyx_deg
from hmodquad.loopback import Link, LoopbackTransport
from hmodquad.presets import preset_structure, preset_trajectory
from hmodquad.structure import build
from hmodquad.trajectory import Trajectory
from hmodquad.sim.physics import StructurePhysics, matrix_to_quat, quat_to_matrix
from hmodquad.sim.world import SimWorld


def test_physics_matches_the_reference_dynamics() -> None:
    s = build(preset_structure("rect6"))
    rs = ref.structure(ref.ref_from_spec(s.spec))
    rng = np.random.default_rng(0)
    for _ in range(20):
        physics = StructurePhysics(s)
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        physics.hover_at(rng.normal(size=3), q)
        physics.state.vel[:] = rng.normal(size=3)
        physics.state.omega[:] = rng.normal(size=3)
        u = rng.uniform(0.0, 1.0, 16)
        physics.thrust = u.copy()  # already at the command: the lag plays no part
        x = np.concatenate([physics.state.pos, physics.state.vel, physics.state.quat, physics.state.omega])
        physics.step(u, 0.001)
        expected = ref.rk4_step(rs, x, u, 0.001)
        got = np.concatenate([physics.state.pos, physics.state.vel, physics.state.quat, physics.state.omega])
        # the physics takes A and the inertia from the core (float32): agree to its precision
        np.testing.assert_allclose(got, expected, rtol=1e-5, atol=1e-8)


def test_rotor_lag_and_limits() -> None:
    physics = StructurePhysics(build(preset_structure("helix4")))
    physics.step(np.full(4, 5.0), 0.03)  # above max thrust, one time constant
    np.testing.assert_allclose(physics.thrust, (1 - np.exp(-1)) * 1.0, rtol=1e-9)
    physics.step(np.full(4, -1.0), 10.0)
    np.testing.assert_allclose(physics.thrust, 0.0, atol=1e-12)


def fly(name: str, pitch_deg: float, seconds: float, *, drop_mocap_at: float | None = None, seed: int = 1):  # type: ignore[no-untyped-def]
    spec = preset_structure(name)
    s = build(spec)
    traj = preset_trajectory(name, pitch_deg)
    r0 = traj.evaluate(0.0)
    _, out0 = Controller(s).thrusts(State.at_rest(r0.pos), r0)
    world = SimWorld(s, r0.pos, matrix_to_quat(out0.R_des @ s.R_SF.T))
    rng = random.Random(seed)
    links = [Link(drift_ppm=rng.uniform(-100, 100), boot_offset_us=rng.randint(0, 10**9)) for _ in spec.modules]
    transport = LoopbackTransport(links, seed=seed, world=world)
    c = Commander(transport, spec, mocap=world.mocap)
    c.configure()
    c.upload_program([(0.0, traj)])
    c.sync(2.0)
    c.arm()
    start = c.start(0.3)
    log = []
    while transport.now_us() < start + int(seconds * 1e6):
        c.pump(0.02)
        t = (transport.last_step_us - start) / 1e6
        if drop_mocap_at is not None and t >= drop_mocap_at:
            world.mocap_on = False
        if t >= 0:
            st = world.physics.state
            log.append((t, st.pos - traj.evaluate(t).pos, euler_zyx_deg(quat_to_matrix(st.quat)), st.pos[2], transport.forces.sum()))
    return c, transport, log


@pytest.mark.parametrize(("name", "pitch_deg"), [("helix4", 0.0), ("rect5", -5.0), ("rect6", 0.0)])
def test_the_papers_experiments_fly_in_closed_loop(name: str, pitch_deg: float) -> None:
    c, _, log = fly(name, pitch_deg, 6.0)
    after = [row for row in log if row[0] > 1.0]
    errors = np.array([np.linalg.norm(row[1]) for row in after])
    assert np.sqrt(np.mean(errors**2)) < 0.02, f"position RMSE {np.sqrt(np.mean(errors**2)):.4f} m"
    euler = np.array([row[2] for row in after])
    if name != "helix4":
        assert np.abs(euler[:, 1] - pitch_deg).max() < 0.5, "pitch held at the reference"
    if name == "rect6":
        assert np.abs(euler[:, 0]).max() < 0.5, "roll held"
    assert all(m == "flying" for m in c.modes())


def test_a_mocap_dropout_in_flight_holds_attitude_then_descends() -> None:
    _, transport, log = fly("rect6", 0.0, 3.5, drop_mocap_at=1.0)
    limits_hold = [row for row in log if 1.2 < row[0] < 2.0]
    descent = [row for row in log if 2.2 < row[0] < 3.5]
    assert all(m.status().mode == "failsafe" for m in transport.modules)
    # holding: level (roll and pitch within a degree), hardly moving vertically
    assert max(abs(row[2][0]) + abs(row[2][1]) for row in limits_hold) < 1.0
    assert abs(limits_hold[-1][3] - limits_hold[0][3]) < 0.1
    # descending blind: going down
    assert descent[-1][3] < descent[0][3] - 0.2
