"""The compiled module runtimes fly the structure's physics, driven by the commander.

Everything a board would run (clock, estimator, program, controller, mixer)
runs per module; the loopback carries every packet with latency and jitter; the
commander relays 120 Hz motion capture with 10 ms of latency. Ideal sensors.
"""

from __future__ import annotations

import numpy as np
import pytest

import reference as ref
from hmodquad.design import euler_zyx_deg
from hmodquad.presets import preset_structure, preset_trajectory
from hmodquad.sim.physics import StructurePhysics, quat_to_matrix
from hmodquad.sim.runner import run
from hmodquad.sim.world import Imperfections, SimWorld
from hmodquad.structure import build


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


def flown(name: str, pitch_deg: float, seconds: float, **kw):  # type: ignore[no-untyped-def]
    """The run's log after the first second: time, position error, S's roll/pitch/yaw, z, total force."""
    r = run(preset_structure(name), preset_trajectory(name, pitch_deg), seconds, imperfections=Imperfections.ideal(), seed=1, **kw)
    c = r.columns
    pos = np.column_stack([c[k] for k in ("x", "y", "z")])
    ref = np.column_stack([c[k] for k in ("x_ref", "y_ref", "z_ref")])
    euler = np.array([euler_zyx_deg(quat_to_matrix(q)) for q in np.column_stack([c[k] for k in ("qw", "qx", "qy", "qz")])])
    return r, c["t"], pos - ref, euler


@pytest.mark.parametrize(("name", "pitch_deg"), [("helix4", 0.0), ("rect5", -5.0), ("rect6", 0.0)])
def test_the_papers_experiments_fly_in_closed_loop(name: str, pitch_deg: float) -> None:
    r, t, error, euler = flown(name, pitch_deg, 6.0)
    after = t > 1.0
    rmse = float(np.sqrt(np.mean(np.sum(error[after] ** 2, axis=1))))
    assert rmse < 0.02, f"position RMSE {rmse:.4f} m"
    if name != "helix4":
        assert np.abs(euler[after, 1] - pitch_deg).max() < 0.5, "pitch held at the reference"
    if name == "rect6":
        assert np.abs(euler[after, 0]).max() < 0.5, "roll held"
    assert all(m.mode == "flying" for m in r.modules)


def test_a_mocap_dropout_in_flight_holds_attitude_then_descends() -> None:
    def drop_at_1s(t: float, world: SimWorld) -> None:
        world.mocap_on = t < 1.0

    r, t, _, euler = flown("rect6", 0.0, 3.5, during=drop_at_1s)
    z = r.columns["z"]
    hold = (t > 1.2) & (t < 2.0)
    descent = (t > 2.2) & (t < 3.5)
    assert all(m.mode == "failsafe" for m in r.modules)
    # holding: level (roll and pitch within a degree), hardly moving vertically
    assert (np.abs(euler[hold, 0]) + np.abs(euler[hold, 1])).max() < 1.0
    assert abs(z[hold][-1] - z[hold][0]) < 0.1
    # descending blind: going down
    assert z[descent][-1] < z[descent][0] - 0.2


BOARD_WORLDS = {
    # a Bolt-like quadratic curve, the true one a little weaker, on a sagging battery
    "bolt": ("board: bolt\n  motor: {thrust_curve: [0.0, 0.25, 0.75]}", {"true_thrust_curve": (0.0, 0.3, 0.65), "battery_charge": 0.6}),
    # light CF2 modules: compensation, THRUST_MIN as idle, 8-bit PWM, on a battery
    "cf2": ("board: cf2\n  mass: 0.025", {"battery_charge": 0.8}),
}


@pytest.mark.parametrize("board", [None, *BOARD_WORLDS])
def test_the_c_world_flies_like_the_numpy_reference_world(board: str | None) -> None:
    """The same ideal session with sim/world.py (numpy, stepped by Python) and sim/csrc (C, batched); with a
    board, the actuator chains of both (sim/actuators.py, sim/csrc/hmq_actuator.c) drive the rotors."""
    from dataclasses import replace

    import yaml

    from hmodquad.commander import Commander
    from hmodquad.loopback import Link, LoopbackTransport
    from hmodquad.sim.cworld import CWorld
    from hmodquad.structure_file import parse_structure

    spec = preset_structure("rect5")
    imp = Imperfections.ideal()
    if board is not None:
        defaults, changes = BOARD_WORLDS[board]
        text = f"defaults:\n  {defaults}\nmodules:\n  - {{position: [0, 0], tilt: {{pitch: -30}}}}\n  - {{position: [-0.12, 0], tilt: {{pitch: 30}}}}\n"
        spec = parse_structure(yaml.safe_load(text), "rect5-board.yaml")
        imp = replace(imp, **changes)
    s = build(spec)
    traj = preset_trajectory("rect5", -5.0)
    start = traj.evaluate(0.0).pos
    quat = np.array([np.cos(np.radians(-2.5)), 0.0, np.sin(np.radians(-2.5)), 0.0])
    finals = []
    voltages = []
    for world in (SimWorld(s, start, quat, imperfections=imp), CWorld(s, start, quat, imperfections=imp)):
        links = [Link(latency_us=1000, jitter_us=2000, drift_ppm=d, boot_offset_us=o) for d, o in ((40, 123), (-70, 98765))]
        transport = LoopbackTransport(links, seed=7, world=world)
        c = Commander(transport, spec, mocap=world.mocap)
        c.configure()
        c.upload_program([(0.0, traj)])
        c.sync(1.0)
        c.arm()
        c.start(0.2)
        c.pump(3.0)
        finals.append(np.array(world.pose_at(transport.now_us())[0]))
        voltages.append([world.chains[i].voltage if isinstance(world, SimWorld) else world.battery_voltage(i) for i in range(2)])
        assert not world.held
    assert np.linalg.norm(finals[0] - start) > 0.05, "it flew somewhere"
    np.testing.assert_allclose(finals[0], finals[1], atol=1e-5)
    np.testing.assert_allclose(voltages[0], voltages[1], rtol=1e-9)


def test_the_c_radio_in_its_ideal_channel_flies_like_the_loopbacks_links() -> None:
    """The numpy twin keeps the loopback's simple link model (latency, jitter, loss per packet). The C channel
    model with airtime off is that model: the same session through SimTransport (the radio in C, ideal channel)
    and through LoopbackTransport (the links in Python), on the same C world, ends in the same place."""
    from hmodquad.commander import Commander
    from hmodquad.loopback import Link, LoopbackTransport
    from hmodquad.sim.cworld import CWorld
    from hmodquad.sim.transport import SimTransport

    spec = preset_structure("rect5")
    s = build(spec)
    traj = preset_trajectory("rect5", -5.0)
    start = traj.evaluate(0.0).pos
    quat = np.array([np.cos(np.radians(-2.5)), 0.0, np.sin(np.radians(-2.5)), 0.0])
    finals = []
    for through_c in (False, True):
        world = CWorld(s, start, quat)  # ideal imperfections: radio_airtime off
        assert world.radio_params is None
        links = [Link(latency_us=1500, jitter_us=0, drift_ppm=d, boot_offset_us=o) for d, o in ((40, 123), (-70, 98765))]
        transport = SimTransport(world, links) if through_c else LoopbackTransport(links, seed=7, world=world)
        c = Commander(transport, spec, mocap=world.mocap)
        c.configure()
        c.upload_program([(0.0, traj)])
        c.sync(1.0)
        c.arm()
        c.start(0.2)
        c.pump(3.0)
        finals.append(np.array(world.pose_at(transport.now_us())[0]))
    assert np.linalg.norm(finals[0] - start) > 0.05, "it flew somewhere"
    np.testing.assert_allclose(finals[0], finals[1], atol=1e-5)
