"""Motor models: the structure file's motor block, the C inversion against numpy, the upload and the mixer."""

from __future__ import annotations

import ctypes as C
import json
import struct
import textwrap
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, strategies as st

import hmodquad.protocol as P
from hmodquad import _native as N
from hmodquad.boards import BOARDS
from hmodquad.cli import main
from hmodquad.control import Controller, State
from hmodquad.motor import MotorModel, curve_problem, thrust
from hmodquad.presets import preset_structure
from hmodquad.structure import StructureSpec, build
from hmodquad.structure_file import load_structure_file, parse_structure
from hmodquad.trajectory import Reference

EPS32 = 2.0**-24  # float32 unit round-off

RECT6_MODULES = """\
modules:
  - {name: m1, position: [0, 0], tilt: {pitch: 30}}
  - {name: m2, position: [-0.12, -0.12], tilt: {pitch: -30}}
  - {name: m3, position: [-0.12, 0], tilt: {roll: 30}}
  - {name: m4, position: [0, -0.12], tilt: {roll: -30}}
"""


def spec_of(text: str) -> StructureSpec:
    import yaml

    return parse_structure(yaml.safe_load(textwrap.dedent(text)), "s.yaml")


def c_motor(curve: tuple[float, float, float], idle: float = 0.0) -> N.Motor:
    m = N.Motor()
    for k in range(3):
        m.curve[k] = curve[k]
    m.idle = idle
    return m


def f32(x: float) -> float:
    return struct.unpack("<f", struct.pack("<f", x))[0]


# ---- the structure file ----


def test_a_motor_block_sets_max_thrust_to_t1_and_min_thrust_to_t_idle() -> None:
    spec = spec_of("defaults:\n  motor: {thrust_curve: [0.01, 0.25, 0.74], idle: 0.1}\n" + RECT6_MODULES)
    p = spec.modules[2].params
    assert p.motor is not None and p.max_thrust == pytest.approx((1.0,) * 4)
    s = build(spec)
    np.testing.assert_allclose(s.max_thrust, 1.0, rtol=1e-6)
    np.testing.assert_allclose(s.min_thrust, 0.01 + 0.025 + 0.0074, rtol=1e-6)
    np.testing.assert_allclose(s.thrust_curves, [[0.01, 0.25, 0.74]] * 16, rtol=1e-7)
    np.testing.assert_allclose(s.idle, 0.1, rtol=1e-7)


def test_per_rotor_curves_and_module_keys_override_defaults_key_by_key() -> None:
    spec = spec_of(
        """\
        defaults:
          motor: {thrust_curve: [0, 0.3, 0.7], idle: 0.05}
        modules:
          - {name: a, position: [0, 0], tilt: {pitch: 10}}
          - name: b
            position: [-0.12, 0]
            motor:
              thrust_curve: [[0, 0.3, 0.7], [0, 0.2, 0.8], [0, 0.3, 0.6], [0, 0.4, 0.6]]
        """
    )
    a, b = (m.params.motor for m in spec.modules)
    assert a is not None and b is not None
    assert b.idle == 0.05, "idle inherited from the defaults' motor block"
    assert b.curves[1] == (0.0, 0.2, 0.8) and spec.modules[1].params.max_thrust == pytest.approx((1.0, 1.0, 0.9, 1.0))


def test_without_a_motor_block_nothing_changes() -> None:
    plain = spec_of(RECT6_MODULES)
    assert all(m.params.motor is None and m.params.board is None for m in plain.modules)
    assert P.encode_config(plain, 0)[0] == 1, "format 1: what modules without motor models take"
    preset = build(preset_structure("rect6"))
    np.testing.assert_array_equal(preset.min_thrust, 0.0)
    np.testing.assert_array_equal(preset.thrust_curves, [[0.0, 1.0, 0.0]] * 16)


def test_a_bolt_without_a_curve_is_linear_with_the_firmwares_idle_and_a_cf2_is_thrust_max() -> None:
    bolt = spec_of("defaults: {board: bolt}\n" + RECT6_MODULES).modules[0].params
    assert bolt.motor == MotorModel.uniform((0.0, 1.0, 0.0), 7000 / 65535)
    cf2 = spec_of("defaults: {board: cf2, mass: 0.03}\nmodules:\n  - {position: [0, 0], tilt: {pitch: 5}}\n")
    p = cf2.modules[0].params
    b = BOARDS["cf2"]
    assert p.max_thrust == (0.12,) * 4 and p.motor == MotorModel.uniform((0.0, 0.12, 0.0), b.thrust_min / b.thrust_max)
    assert build(cf2).min_thrust == pytest.approx([b.thrust_min] * 4, rel=1e-6)


BAD_MOTOR_FILES = {
    "decreasing at 1": ("defaults:\n  motor: {thrust_curve: [0, 1.0, -0.6]}\n", "defaults.motor.thrust_curve", "decreasing on [0, 1]"),
    "decreasing at 0": ("defaults:\n  motor: {thrust_curve: [0.2, -0.1, 0.9]}\n", "defaults.motor.thrust_curve", "decreasing on [0, 1]"),
    "negative at 0": ("defaults:\n  motor: {thrust_curve: [-0.01, 0.3, 0.7]}\n", "defaults.motor.thrust_curve", "T(0)"),
    "flat": ("defaults:\n  motor: {thrust_curve: [0.5, 0, 0]}\n", "defaults.motor.thrust_curve", "flat"),
    "wrong length": ("defaults:\n  motor: {thrust_curve: [0.3, 0.7]}\n", "defaults.motor.thrust_curve", "expected [c0, c1, c2]"),
    "four numbers": ("defaults:\n  motor: {thrust_curve: [0, 0.3, 0.7, 0]}\n", "defaults.motor.thrust_curve", "or 4 of them"),
    "per rotor, one bad": (
        "defaults:\n  motor: {thrust_curve: [[0, 0.3, 0.7], [0, 0.3, 0.7], [0, 0.9, -0.5], [0, 0.3, 0.7]]}\n",
        "defaults.motor.thrust_curve[2]", "decreasing",
    ),
    "per rotor, short row": (
        "defaults:\n  motor: {thrust_curve: [[0, 0.3, 0.7], [0, 0.3], [0, 0.3, 0.7], [0, 0.3, 0.7]]}\n",
        "defaults.motor.thrust_curve[1]", "list of 3 numbers",
    ),
    "not a number": ("defaults:\n  motor: {thrust_curve: [0, big, 0.7]}\n", "defaults.motor.thrust_curve[1]", "expected a number"),
    "nan": ("defaults:\n  motor: {thrust_curve: [0, .nan, 0.7]}\n", "defaults.motor.thrust_curve[1]", "finite"),
    "disagreeing max_thrust": (
        "defaults:\n  max_thrust: 1.0\n  motor: {thrust_curve: [0, 0.2, 0.6]}\n",
        "defaults.motor.thrust_curve", "disagrees with max_thrust",
    ),
    "disagreeing inherited max_thrust": (
        "defaults:\n  max_thrust: 1.0\nmodules:\n  - position: [0, 0]\n    motor: {thrust_curve: [0, 0.3, 0.8]}\n",
        "modules[0].motor.thrust_curve", "from defaults.max_thrust",
    ),
    "idle of 1": ("defaults:\n  motor: {thrust_curve: [0, 0.3, 0.7], idle: 1.0}\n", "defaults.motor.idle", "[0, 1)"),
    "negative idle": ("defaults:\n  motor: {idle: -0.1}\n", "defaults.motor.idle", ">= 0"),
    "unknown motor key": ("defaults:\n  motor: {curve: [0, 1, 0]}\n", "defaults.motor.curve", "unknown key"),
    "motor not a mapping": ("defaults:\n  motor: [0, 1, 0]\n", "defaults.motor", "expected a mapping"),
    "unknown board": ("defaults:\n  board: cf3\n", "defaults.board", "expected one of bolt"),
    "cf2 curve": ("defaults:\n  board: cf2\n  motor: {thrust_curve: [0, 0.05, 0.1]}\n", "defaults.motor.thrust_curve", "THRUST_MAX"),
    "cf2 max_thrust": ("defaults:\n  board: cf2\n  max_thrust: 0.15\n", "defaults.max_thrust", "THRUST_MAX = 0.12"),
    "cf2 idle in the dead zone": ("defaults:\n  board: cf2\n  motor: {idle: 0.05}\n", "defaults.motor.idle", "THRUST_MIN"),
}


@pytest.mark.parametrize("case", sorted(BAD_MOTOR_FILES))
def test_bad_motor_blocks_get_one_line_naming_the_field_and_exit_2(case: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    head, field, words = BAD_MOTOR_FILES[case]
    path = tmp_path / "bad.yaml"
    path.write_text(head + ("" if "modules:" in head else "modules:\n  - position: [0, 0]\n    tilt: {pitch: 10}\n"))
    assert main(["design", str(path)]) == 2
    out, err = capsys.readouterr()
    lines = err.strip().splitlines()
    assert out == "" and len(lines) == 1, err
    assert f": {field}: " in lines[0] and words in lines[0], lines[0]


def test_design_prints_each_modules_curve_and_reports_it_in_json(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "bolt.yaml"
    path.write_text("defaults:\n  board: bolt\n  motor: {thrust_curve: [0, 0.25, 0.75]}\n" + RECT6_MODULES)
    assert main(["design", str(path)]) == 0
    text = capsys.readouterr().out
    assert text.count("motor bolt, T(u) = 0 + 0.25 u + 0.75 u^2 N, idle 0.1068") == 4
    assert main(["design", str(path), "--json"]) == 0
    r = json.loads(capsys.readouterr().out)
    m = r["modules"][1]["motor"]
    assert m["thrust_curve"] == [[0.0, 0.25, 0.75]] * 4 and m["max_thrust"] == [1.0] * 4
    assert m["idle"] == pytest.approx(7000 / 65535, abs=1e-6) and r["modules"][1]["board"] == "bolt"
    # hover: 0.3823 N per rotor is u = 0.5665 on this curve (0.75 u^2 + 0.25 u = 0.3823)
    u = (-0.25 + np.sqrt(0.25**2 + 4 * 0.75 * 0.382307)) / 1.5
    assert m["hover_command"] == pytest.approx([u] * 4, abs=1e-5)
    assert main(["design", "rect6"]) == 0
    assert "motor" not in capsys.readouterr().out, "files without motors print as they always did"
    assert main(["design", "rect6", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["modules"][0]["motor"]["model"] == "linear"


def test_an_idle_the_hover_needs_less_than_is_not_feasible() -> None:
    # rect6 hovers at 0.382 N per rotor; an idle giving 0.5 N cannot go that low
    spec = spec_of("defaults:\n  motor: {thrust_curve: [0, 0.25, 0.75], idle: 0.7}\n" + RECT6_MODULES)
    assert not build(spec).hover.feasible


# ---- the C core against numpy ----


def c_command(m: N.Motor, t: float) -> float:
    return float(N.lib().hmq_motor_command(C.byref(m), t))


def bisect_inverse(c: tuple[float, float, float], t: np.ndarray) -> np.ndarray:
    """The numpy reference: T is increasing, so bisection on [0, 1] in float64 finds T^-1 (clipped)."""
    lo, hi = np.zeros_like(t), np.ones_like(t)
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        below = thrust(c, mid) < t
        lo, hi = np.where(below, mid, lo), np.where(below, hi, mid)
    return 0.5 * (lo + hi)


floats32 = st.floats(width=32, allow_nan=False, allow_infinity=False)


@st.composite
def valid_curves(draw: st.DrawFn) -> tuple[float, float, float]:
    """Curves the checks accept, float32 exactly, from linear to pure quadratic to concave, 1e-3..50 N."""
    scale = draw(st.floats(1e-3, 50.0))
    c0 = f32(scale * draw(st.sampled_from([0.0, 0.0, 1e-6, 0.01, 0.2, 1.0])))
    c2_share = draw(st.sampled_from([-0.49, -0.2, 0.0, 1e-7, 1e-3, 0.3, 0.75, 1.0]))  # c2 / (c1 + c2)
    top = scale * draw(st.floats(0.1, 1.0))
    c1, c2 = f32(top * (1 - c2_share)), f32(top * c2_share)
    if c2_share == 1.0:
        c1 = 0.0
    assert curve_problem((c0, c1, c2)) is None
    return (c0, c1, c2)


@given(valid_curves(), st.lists(st.floats(-0.2, 1.2), min_size=1, max_size=40))
def test_the_c_inversion_matches_numpy_within_a_derived_tolerance(c: tuple[float, float, float], fractions: list[float]) -> None:
    """|T(u_C) - t| <= 16 eps (|c0| + |c1| + |c2| + |t|): about eight float32 operations, each within eps of
    a quantity that magnitude bounds, doubled; it holds where T' is 0 too (a quadratic's double root).
    Forward: |u_C - u_ref| <= that / min(T'(u_C), T'(u_ref)) by the mean value theorem (T' is linear)."""
    m = c_motor(c)
    t0, t1 = c[0], c[0] + c[1] + c[2]
    ts = np.array([f32(t0 + f * (t1 - t0)) for f in fractions])
    u_ref = bisect_inverse(c, np.clip(ts, t0, t1))
    for t, ur in zip(ts, u_ref):
        u = c_command(m, float(t))
        assert 0.0 <= u <= 1.0
        if t <= t0:
            assert u == 0.0
            continue
        if t >= t1:
            assert u == 1.0
            continue
        tol = 16 * EPS32 * (abs(c[0]) + abs(c[1]) + abs(c[2]) + abs(t))
        assert abs(float(thrust(c, u)) - t) <= tol, (c, t, u)
        slope = min(c[1] + 2 * c[2] * u, c[1] + 2 * c[2] * ur)
        if slope > 0:
            assert abs(u - ur) <= (tol + 1e-12) / slope + 2 * EPS32


def test_the_c_inversion_over_random_curves_and_commands(capsys: pytest.CaptureFixture[str]) -> None:
    """A sweep beside the property test: 2,000 random curves x 25 thrusts, every one checked backward (the
    thrust the command gives) and forward (against numpy's inverse, by bisection over all cases at once),
    the count and the worst case printed."""
    rng = np.random.default_rng(11)
    curves, thrusts, commands = [], [], []
    while len(curves) < 2000:
        scale = 10 ** rng.uniform(-2.5, 1.5)
        share = rng.uniform(-0.5, 1.0)
        top = scale * rng.uniform(0.1, 1.0)
        c = (f32(scale * rng.choice([0.0, 0.02, 0.3])), f32(max(0.0, top * (1 - share))), f32(top * share))
        if curve_problem(c) is not None:
            continue  # share at -0.5 can round to a decreasing curve: those the checks refuse (tested above)
        m = c_motor(c)
        ts = rng.uniform(c[0], c[0] + c[1] + c[2], 25).astype(np.float32).astype(np.float64)
        curves.append(c)
        thrusts.append(ts)
        commands.append([c_command(m, float(t)) for t in ts])
    k = np.repeat(np.array(curves), 25, axis=0)  # (50000, 3)
    t, u = np.concatenate(thrusts), np.array(commands).ravel()
    T = lambda x: k[:, 0] + x * (k[:, 1] + x * k[:, 2])  # noqa: E731
    tol = 16 * EPS32 * (np.abs(k).sum(axis=1) + np.abs(t))
    err = np.abs(T(u) - t)
    assert np.all(err <= tol), np.flatnonzero(err > tol)[:5]
    lo, hi = np.zeros_like(t), np.ones_like(t)
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        below = T(mid) < t
        lo, hi = np.where(below, mid, lo), np.where(below, hi, mid)
    u_ref = 0.5 * (lo + hi)
    slope = np.minimum(k[:, 1] + 2 * k[:, 2] * u, k[:, 1] + 2 * k[:, 2] * u_ref)
    bound = np.where(slope > 0, (tol + 1e-12) / np.maximum(slope, 1e-300), 1.0) + 2 * EPS32
    assert np.all(np.abs(u - u_ref) <= bound), np.flatnonzero(np.abs(u - u_ref) > bound)[:5]
    with capsys.disabled():
        print(f"\n  C motor inversion: {len(t)} (curve, thrust) cases checked, worst backward error "
              f"{np.max(err / tol):.3f} of the tolerance, worst forward {np.max(np.abs(u - u_ref) / bound):.3f} of its bound")
    assert len(t) == 50_000


@given(floats32, floats32, floats32, floats32)
def test_the_c_checks_refuse_exactly_what_python_refuses(c0: float, c1: float, c2: float, idle: float) -> None:
    code = N.lib().hmq_motor_validate(C.byref(c_motor((c0, c1, c2), idle)))
    problem = MotorModel.uniform((c0, c1, c2), idle).problem()
    assert (code == 0) == (problem is None), (c0, c1, c2, idle, code, problem)
    if problem is not None and "idle" not in problem:
        assert code == -30


def test_without_a_motor_model_the_command_is_todays_thrust_over_max_clipped() -> None:
    m = N.Motor()
    N.lib().hmq_motor_linear(C.byref(m), 0.83)
    rng = np.random.default_rng(3)
    for t in [f32(v) for v in rng.uniform(-0.5, 1.5, 2000)] + [0.0, 0.83, float("inf"), -float("inf")]:
        expected = min(max(np.float32(t) / np.float32(0.83), np.float32(0.0)), np.float32(1.0))
        assert c_command(m, t) == float(expected)
    assert c_command(m, float("nan")) == 0.0, "NaN never reaches a motor"


def test_the_mixer_turns_each_allocated_thrust_into_its_rotors_command() -> None:
    """Contract 1: the bounded allocation (issue 13) gives each rotor a thrust within [T(idle), T(1)],
    and the mixer's last stage turns exactly that thrust into the board's command through the curve."""
    text = "defaults:\n  motor: {thrust_curve: [0.02, 0.3, 0.68], idle: 0.1}\n" + RECT6_MODULES
    s = build(spec_of(text))
    np.testing.assert_allclose(s.min_thrust, 0.02 + 0.3 * 0.1 + 0.68 * 0.01, rtol=1e-6)  # T(idle)
    ctl = Controller(s)
    rng = np.random.default_rng(5)
    bounded = 0
    for _ in range(50):
        state = State(rng.normal(0, 0.2, 3) + [0, 0, 1], rng.normal(0, 0.3, 3), np.array([1.0, 0, 0, 0]), rng.normal(0, 0.5, 3))
        ref = Reference.hover((0.0, 0.0, 1.0))
        for i in range(4):
            forces, _ = ctl.module_forces(i, state, ref)
            thrust = ctl.last_allocation
            bounded += bool(ctl._work.bounded)
            for j in range(4):
                c = 4 * i + j
                # the solver adds its step to the pseudo-inverse's thrust in float32: one rounding of
                # a value of at most max_thrust, i.e. eps32 * max_thrust either side of the bound
                ulp = float(np.finfo(np.float32).eps) * s.max_thrust[c]
                assert s.min_thrust[c] - ulp <= thrust[c] <= s.max_thrust[c] + ulp
                assert forces[j] == c_command(c_motor(tuple(s.thrust_curves[c]), 0.1), float(thrust[c]))
                # at T(idle) less one rounding the inverse is the idle command less T'(idle)^-1 * ulp
                assert forces[j] >= 0.1 - ulp / (0.3 + 2 * 0.68 * 0.1) - 1e-6, "at least T(idle): at least idle"
    assert bounded > 0, "some states must leave the pseudo-inverse's range, or the bounds go untested"
    print(f"mixer: 200 module steps, {bounded} with the bounded allocation active")


# ---- the upload ----


def test_format_2_carries_the_motor_model_to_the_c_decoder() -> None:
    spec = spec_of(
        "defaults:\n  motor: {thrust_curve: [[0, 0.3, 0.7], [0.01, 0.2, 0.79], [0, 0.3, 0.7], [0, 0.35, 0.65]], idle: 0.08}\n"
        + RECT6_MODULES
    )
    blob = P.encode_config(spec, 3)
    assert blob[0] == 2 and len(blob) == 3 + 4 * (85 + 53)
    out, idx = N.StructureSpec(), C.c_uint8()
    assert N.lib().hmq_decode_config(blob, len(blob), C.byref(out), C.byref(idx)) == 0
    p = out.modules[2].params
    assert p.has_motor and p.motor[1].curve[:] == [f32(0.01), f32(0.2), f32(0.79)] and p.motor[3].idle == f32(0.08)
    for bad in (blob[:-1], blob + b"\x00", b"\x03" + blob[1:]):
        assert N.lib().hmq_decode_config(bad, len(bad), C.byref(out), C.byref(idx)) == -47


def test_a_format_1_upload_is_still_taken_as_linear_rotors() -> None:
    spec = preset_structure("rect5")
    blob = P.encode_config(spec, 1)
    assert blob[0] == 1
    out, idx = N.StructureSpec(), C.c_uint8()
    assert N.lib().hmq_decode_config(blob, len(blob), C.byref(out), C.byref(idx)) == 0
    assert not any(out.modules[i].params.has_motor for i in range(2))


def test_a_forged_upload_with_a_bad_curve_is_refused_and_the_old_configuration_stays() -> None:
    from hmodquad.commander import Commander
    from hmodquad.loopback import Link, LoopbackTransport

    good = spec_of("defaults:\n  motor: {thrust_curve: [0, 0.3, 0.7]}\n" + RECT6_MODULES)
    t = LoopbackTransport([Link() for _ in range(4)])
    report = Commander(t, good).configure()
    assert len(set(report.digests)) == 1 and report.digests[0] == report.host_digest
    for forged_curve, max_thrust, code in (((0.0, 1.2, -0.7), 0.5, -30), ((0.0, 0.3, 0.7), 0.9, -30), ((-0.1, 0.4, 0.7), 1.0, -30)):
        bad_motor = MotorModel.uniform(forged_curve, 0.0)
        m0 = good.modules[0]
        forged = replace(good, modules=(replace(m0, params=replace(m0.params, motor=bad_motor, max_thrust=(max_thrust,) * 4)),) + good.modules[1:])
        module = t.modules[0]
        before = module.status()
        blob = P.encode_config(forged, 0)
        module.receive(P.UploadBegin(P.UPLOAD_CONFIG, len(blob), P.crc32(blob)).encode(), 10)
        for chunk in P.chunks(P.UPLOAD_CONFIG, blob):
            module.receive(chunk.encode(), 10)
        module.pop_tx()
        module.receive(P.UploadCommit(P.UPLOAD_CONFIG).encode(), 10)
        (reply,) = [P.decode(p) for p in module.pop_tx() if P.decode(p).TYPE == P.CommitResult.TYPE]
        assert reply.code == code
        assert module.status().configured and module.status().dof == before.dof


def test_the_digest_covers_the_motor_model() -> None:
    def digest(text: str) -> int:
        return int(N.lib().hmq_config_digest(C.byref(build(spec_of(text)).config)))

    base = digest("defaults:\n  motor: {thrust_curve: [0, 0.3, 0.7], idle: 0.1}\n" + RECT6_MODULES)
    assert base != digest("defaults:\n  motor: {thrust_curve: [0, 0.3, 0.7], idle: 0.12}\n" + RECT6_MODULES)
    assert base != digest("defaults:\n  motor: {thrust_curve: [0, 0.2, 0.8], idle: 0.1}\n" + RECT6_MODULES)
    assert digest(RECT6_MODULES) == digest("defaults:\n  motor: {thrust_curve: [0, 1.0, 0]}\n" + RECT6_MODULES), (
        "a linear curve is the same configuration as no motor model"
    )


def test_the_shared_upload_vectors_are_byte_identical() -> None:
    vectors = json.loads((Path(__file__).resolve().parent.parent / "firmware" / "upload-vectors.json").read_text())
    uploads = [v for v in vectors if v.get("upload") == "config"]
    assert {v["name"] for v in uploads} == {"config format 1", "config format 2"}
    for v in uploads:
        spec = spec_of(v["structure"])
        blob = P.encode_config(spec, v["index"])
        assert blob.hex() == v["hex"], v["name"]
        out, idx = N.StructureSpec(), C.c_uint8()
        assert N.lib().hmq_decode_config(blob, len(blob), C.byref(out), C.byref(idx)) == 0


def test_loading_a_file_with_a_motor_block(tmp_path: Path) -> None:
    path = tmp_path / "m.yaml"
    path.write_text("defaults:\n  motor:\n    thrust_curve: [0, 0.25, 0.75]\n    idle: 0.1\n" + RECT6_MODULES)
    spec = load_structure_file(path)
    assert spec.modules[0].params.motor == MotorModel.uniform((0.0, 0.25, 0.75), 0.1)
