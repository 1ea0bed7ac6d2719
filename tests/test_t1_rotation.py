"""T1 rotation as an input (SPEC §4.6): the rotating-frame torso drive, closed-form checks,
translation-only pulses unchanged, and the pulse file's new columns."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from neckreflex.control import ControllerConfig, ReflexController
from neckreflex.model.rotating import FrameForces
from neckreflex.sim.loading import (
    ALPHA_MAX_ABS_RAD_S2,
    OMEGA_MAX_ABS_RAD_S,
    TorsoPulse,
    pulse_run_problems,
    read_pulse_csv,
)
from neckreflex.sim.loop import simulate

DT = 5e-4

# ---------------------------------------------------------------- the formula against real turning
_PENDULUM = """
<mujoco>
  <option timestep="{dt}" gravity="0 0 {gz}" integrator="implicitfast"/>
  <worldbody>
    <body name="base">
      {base_joint}
      <inertial pos="0 0 0" mass="{base_mass}" diaginertia="{base_I} {base_I} {base_I}"/>
      <body name="l1" pos="0.03 -0.02 0.08">
        <joint name="h1" type="hinge" axis="1 0 0" stiffness="4" damping="0.05"/>
        <joint name="h2" type="hinge" axis="0 1 0" stiffness="6" damping="0.05"/>
        <inertial pos="0.01 0.02 0.05" mass="0.7" fullinertia="0.004 0.003 0.002 0.0004 -0.0003 0.0002"/>
        <body name="l2" pos="0.0 0.03 0.10">
          <joint name="h3" type="hinge" axis="0.3 0.2 0.93" stiffness="2" damping="0.02"/>
          <inertial pos="0.04 -0.01 0.06" mass="3.0" fullinertia="0.02 0.015 0.01 0.002 0.001 -0.003"/>
        </body>
      </body>
    </body>
  </worldbody>
</mujoco>
"""


def _hinges(m, d):
    return np.array([d.qpos[m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, n)]]
                     for n in ("h1", "h2", "h3")])


@pytest.mark.parametrize("torque", [(0.0, 0.0, 0.0), (2.0e7, -1.0e7, 3.0e7)])
def test_rotating_frame_forces_match_a_base_that_mujoco_really_turns(torque):
    """Model A: the base really turns in MuJoCo (a ball joint, 10⁷ times heavier than the links,
    spinning at ω0, with a constant world torque: a constant angular acceleration whose axis
    differs from ω's). Model B: the base fixed, the links driven only by FrameForces with A's
    ω and α read in the base frame, and gravity turned with the base. The links' motion
    relative to the base must agree (Euler, centrifugal, Coriolis and gyroscopic terms all act:
    asymmetric inertias, three hinges, ω not along a principal axis)."""
    dt, I0, gz = 1e-4, 1.0e7, -9.81
    A = mujoco.MjModel.from_xml_string(_PENDULUM.format(dt=dt, gz=gz, base_joint='<joint name="ball" type="ball"/>',
                                                        base_mass=1e7, base_I=I0))
    B = mujoco.MjModel.from_xml_string(_PENDULUM.format(dt=dt, gz=0.0, base_joint="", base_mass=1e7, base_I=I0))
    da, db = mujoco.MjData(A), mujoco.MjData(B)
    w0 = np.array([1.5, -3.0, 2.0])  # rad/s, the base frame (= world at t = 0)
    da.qvel[0:3] = w0
    tau_w = np.array(torque, dtype=float)
    da.qfrc_applied[0:3] = 0.0
    ff = FrameForces(B, db, np.zeros(3))
    g_world = np.array([0.0, 0.0, gz])
    n = int(round(0.6 / dt))
    mujoco.mj_forward(A, da)
    for _ in range(n):
        Rb = da.xmat[1].reshape(3, 3)  # base orientation (world <- base)
        da.xfrc_applied[1, 3:6] = tau_w  # the world torque on the base
        wb = da.qvel[0:3].copy()  # ball joint velocity: the base frame
        alpha_b = Rb.T @ tau_w / I0  # isotropic inertia: dω_b/dt = Rᵀ τ / I0 (links' reaction < 1e-7)
        B.opt.gravity[:] = Rb.T @ g_world
        mujoco.mj_step1(B, db)
        ff.apply(wb, alpha_b)
        mujoco.mj_step2(B, db)
        mujoco.mj_step(A, da)
    qa, qb = _hinges(A, da), _hinges(B, db)
    swing = np.max(np.abs(qa))
    assert swing > 0.3  # the links really swung (rad)
    assert np.max(np.abs(qa - qb)) < 2e-3 * swing, (qa, qb)
    # and without the inertial forces B is far off: the test can fail
    assert np.max(np.linalg.norm(ff.wrench(wb, alpha_b)[:, :3], axis=1)) > 1.0


# ---------------------------------------------------------------- the plant, neck welded rigid
def _welded_plant(omega, alpha=(0.0, 0.0, 0.0)):
    from neckreflex.model.plant import Plant

    p = Plant(dt=DT)
    p.set_gravity([0.0, 0.0, 0.0])
    p.set_head_support(True)  # the skull welded to the torso
    p.set_frame_motion(omega, alpha)
    return p


def _support_force_on_head_j211(p):
    """The force that the neck (the C1 joint) and the weld exert on the skull, J211, read from
    MuJoCo's own constraint and joint forces (mj_rnePostConstraint)."""
    from neckreflex.model.builder import WORLD_TO_J211 as W

    m, d = p.model, p.data
    mujoco.mj_rnePostConstraint(m, d)
    sk = p.info.body_id["skull"]
    joint = d.cfrc_int[sk, 3:6]
    weld = d.cfrc_ext[sk, 3:6] - d.xfrc_applied[sk, 0:3]  # external: the weld (+ the applied wrench)
    return W @ (joint + weld)


def test_welded_neck_under_constant_omega_needs_omega_cross_omega_cross_r():
    """Constant ω, no gravity, neck welded: the head CG moves on a circle about T1's axis, so
    the neck must supply m·ω×(ω×r) (r: head CG from the T1 origin, J211)."""
    w = np.array([0.0, -5.0, 2.0])
    p = _welded_plant(w)
    for _ in range(2000):
        p.step()
    r = p.head_cg()
    mh = p.model.body_mass[p.info.body_id["skull"]]
    expected = mh * np.cross(w, np.cross(w, r))
    got = _support_force_on_head_j211(p)
    assert np.linalg.norm(expected) > 10.0
    assert np.allclose(got, expected, rtol=0, atol=2e-3 * np.linalg.norm(expected)), (got, expected)
    assert np.max(np.abs(p.data.qvel)) < 1e-4  # at rest relative to T1


def test_welded_neck_under_constant_alpha_adds_alpha_cross_r():
    """ω = α·t from rest: the neck must supply m·(α×r + ω×(ω×r)) at every instant."""
    al = np.array([30.0, -40.0, 0.0])
    p = _welded_plant([0.0, 0.0, 0.0], al)
    n = 400
    for k in range(n):
        p.set_frame_motion(al * k * DT, al)
        p.step()
    p.set_frame_motion(al * n * DT, al)
    p._frame_forces.apply(*p._frame_motion)  # the wrench of the current instant, as step() would
    w = al * n * DT
    r = p.head_cg()
    mh = p.model.body_mass[p.info.body_id["skull"]]
    expected = mh * (np.cross(al, r) + np.cross(w, np.cross(w, r)))
    only_centripetal = mh * np.cross(w, np.cross(w, r))
    got = _support_force_on_head_j211(p)
    tol = 5e-3 * np.linalg.norm(expected)
    assert np.allclose(got, expected, rtol=0, atol=tol), (got, expected)
    assert np.linalg.norm(got - only_centripetal) > 10 * tol  # the α×r term is there


# ---------------------------------------------------------------- gravity turns with T1
def _tilt_pulse(axis, angle_deg, duration_s, record_s, *, accel=None):
    t = np.round(np.arange(0.0, record_s + 1e-9, 1e-3), 9)
    th = math.radians(angle_deg)
    w = np.zeros((t.size, 3))
    # a half-sine angular velocity: the angle rises smoothly from 0 to th over duration_s
    w[:, "xyz".index(axis)] = np.where(t < duration_s, th * math.pi / (2 * duration_s)
                                       * np.sin(math.pi * t / duration_s), 0.0)
    a = np.zeros((t.size, 3)) if accel is None else accel
    return TorsoPulse(t, a, gravity=(0.0, 0.0, 9.81), omega=w, source=f"tilt-{axis}")


def _g_after(axis, angle_rad):
    """Gravity (0, 0, g) seen from a frame turned by angle_rad about its own x, y or z axis."""
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    g = 9.81
    return {"x": (0.0, g * s, g * c), "y": (-g * s, 0.0, g * c), "z": (0.0, 0.0, g)}[axis]


@pytest.mark.parametrize("axis,angle", [
    ("y", -10.0),  # T1 flexion (wy < 0): gravity gains a forward (+x) component in T1's frame
    ("x", 25.0),  # right lateral bending of T1 (wx > 0): T1's right side goes down, gravity leans to +y
    ("z", 40.0),  # axial rotation keeps gravity on z
])
def test_gravity_direction_in_the_t1_frame_after_a_known_tilt(axis, angle):
    pulse = _tilt_pulse(axis, angle, 0.2, 0.3)
    field, omega, alpha, R = pulse.frame_table(600, DT)
    # the angle T1 turned: the integral of the record's (piecewise-linear) angular velocity
    k = "xyz".index(axis)
    turned = float(np.sum(0.5 * (pulse.omega[1:, k] + pulse.omega[:-1, k]) * np.diff(pulse.time_s)))
    assert turned == pytest.approx(math.radians(angle), rel=1e-4)
    expected = _g_after(axis, turned)
    assert np.allclose(field[-1], expected, rtol=0, atol=1e-9)
    assert np.array_equal(field[0], [0.0, 0.0, 9.81])
    if axis == "y":  # the signs in words: flexion tips gravity forward in T1's frame
        assert field[-1][0] > 1.7
    if axis == "x":
        assert field[-1][1] > 4.1
    # one instant alone (TorsoPulse.field) gives the same direction
    assert np.allclose(pulse.field(0.3), expected, rtol=0, atol=1e-9)


@pytest.mark.slow
def test_slow_tilt_of_t1_gives_the_static_posture_of_tilted_gravity():
    """A slow 10° flexion tilt of T1, then held: the passive neck comes to the static posture
    it has in gravity tilted by 10° (Plant.static_equilibrium, found independently)."""
    from neckreflex.model.plant import Plant
    from neckreflex.sim.batch import Job, simulate_many

    pulse = _tilt_pulse("y", -10.0, 1.0, 3.0)
    ctl = ReflexController(ControllerConfig(mode="passive", a_min=0.05), dt=DT)
    (_, res), = list(simulate_many([Job(ctl, pulse, 3.0, max_head_displacement_m=1.0)], batch_size=1,
                                   support_cache={}))
    if isinstance(res, BaseException):
        raise res
    th = math.radians(10.0)
    ref = Plant(dt=DT)
    ref.set_gravity([9.81 * math.sin(th), 0.0, 9.81 * math.cos(th)])
    eq = ref.static_equilibrium(np.zeros(188))
    end = res.head_cg_m[-1]
    assert np.ptp(res.head_cg_m[-500:], axis=0).max() < 1e-3  # settled (m)
    assert np.linalg.norm(end - ref.head_cg()) < 2e-4, (end, ref.head_cg(), eq["residual_Nm"])
    # and it is not the untilted posture
    up = Plant(dt=DT)
    up.set_gravity([0.0, 0.0, 9.81])
    up.static_equilibrium(np.zeros(188))
    assert np.linalg.norm(end - up.head_cg()) > 5e-3


# ---------------------------------------------------------------- translation-only: unchanged
def _pulse_arrays(n=301):
    t = np.round(np.arange(n) * 1e-3, 9)
    a = np.zeros((n, 3))
    a[:, 0] = -9.81 * np.sin(np.pi * t / 0.3)
    a[:, 2] = 2.0 * np.sin(np.pi * t / 0.15)
    return t, a


def _ctl():
    return ReflexController(ControllerConfig(mode="KMLF", a_min=0.05), dt=DT)


def test_zero_rotation_gives_bit_identical_results_to_a_translation_only_pulse():
    """The rotating machinery with ω ≡ 0 (frame table, wrenches, MuJoCo's own smooth forces) adds
    exact zeros: the same bits as the translation-only path, in the reference loop."""
    from neckreflex.model.plant import Plant

    t, a = _pulse_arrays(201)
    plain = TorsoPulse(t, a, source="plain")
    zero = TorsoPulse(t, a, omega=np.zeros_like(a), source="zero")
    assert not plain.rotating and zero.rotating
    p = Plant(dt=DT)
    r1 = simulate(p, _ctl(), plain, 0.1)
    r2 = simulate(p, _ctl(), zero, 0.1)
    assert np.array_equal(r1.head_cg_m, r2.head_cg_m)
    assert np.array_equal(r1.activations, r2.activations)
    assert np.array_equal(r1.gravity_m_s2, r2.gravity_m_s2)


def test_translation_only_pulse_never_touches_the_rotation_path(monkeypatch):
    """A pulse without wx, wy, wz runs exactly today's code: no frame table, no wrench."""
    from neckreflex.model import rotating
    from neckreflex.sim.batch import Job, simulate_many

    def boom(*a, **k):
        raise AssertionError("rotation path used by a translation-only pulse")

    monkeypatch.setattr(TorsoPulse, "frame_table", boom)
    monkeypatch.setattr(rotating.FrameForces, "apply", boom)
    t, a = _pulse_arrays(101)
    pulse = TorsoPulse(t, a, source="plain")
    for kernels in ("reference", "numba"):
        (_, res), = list(simulate_many([Job(_ctl(), pulse, 0.05)], batch_size=1, kernels=kernels, support_cache={}))
        assert not isinstance(res, BaseException), res


def test_rotating_pulse_batch_engine_equals_the_reference_loop():
    """The engine's reference loop (where numba cannot be used): bit for bit; compiled kernels:
    within round-off (docs/architecture.md)."""
    from neckreflex.model.plant import Plant
    from neckreflex.sim.batch import Job, simulate_many

    t, a = _pulse_arrays(201)
    w = np.zeros_like(a)
    w[:, 1] = -4.0 * np.sin(np.pi * t / 0.2)
    w[:, 0] = 1.0 * np.sin(np.pi * t / 0.1)
    pulse = TorsoPulse(t, a, gravity=(0.0, 0.0, 9.81), omega=w, source="rot")
    ref = simulate(Plant(dt=DT), _ctl(), pulse, 0.1)
    got = {}
    for kernels in ("reference", "numba"):
        jobs = [Job(_ctl(), pulse, 0.1), Job(_ctl(), TorsoPulse(t, a, source="plain"), 0.1)]
        for i, res in simulate_many(jobs, batch_size=2, kernels=kernels, support_cache={}):
            assert not isinstance(res, BaseException), res
            if i == 0:
                got[kernels] = res
    assert np.array_equal(got["reference"].head_cg_m, ref.head_cg_m)
    assert np.array_equal(got["reference"].activations, ref.activations)
    assert np.max(np.abs(got["numba"].head_cg_m - ref.head_cg_m)) < 1e-9
    # rotation changes the response: this is not the translation-only run
    plain = simulate(Plant(dt=DT), _ctl(), TorsoPulse(t, a, source="plain"), 0.1)
    assert np.max(np.abs(plain.head_cg_m - ref.head_cg_m)) > 1e-3


# ---------------------------------------------------------------- the pulse file
def test_pulse_csv_with_angular_velocity_columns(tmp_path):
    f = tmp_path / "p.csv"
    f.write_text("time_s,ax,ay,az,wx,wy,wz\n0,0,0,0,0,0,0\n0.1,-2,0,0,0.5,-1,0\n0.2,0,0,0,0,0,0\n")
    p = read_pulse_csv(f)
    assert p.rotating and np.allclose(p.omega[1], [0.5, -1.0, 0.0]) and np.allclose(p.accel[1], [-2, 0, 0])
    g = tmp_path / "g.csv"
    g.write_text("time_s,ax_g,ay_g,az_g,wx_deg_s,wy_deg_s,wz_deg_s\n0,0,0,0,0,0,0\n0.1,0.1,0,0,90,0,0\n")
    q = read_pulse_csv(g)
    assert np.allclose(q.omega[1], [math.pi / 2, 0, 0]) and np.allclose(q.accel[1], [0.981, 0, 0])
    # the line-by-line reader (a comment line sends it there) reads the same
    h = tmp_path / "h.csv"
    h.write_text("# T1 of a test\ntime_s,ax,ay,az,wx,wy,wz\n0,0,0,0,0,0,0\n0.1,-2,0,0,0.5,-1,0\n0.2,0,0,0,0,0,0\n")
    assert np.array_equal(read_pulse_csv(h).omega, p.omega)
    # rotation alone arms the dynamic onset
    r = tmp_path / "r.csv"
    r.write_text("time_s,ax,ay,az,wx,wy,wz\n0,0,0,0,0,0,0\n0.05,0,0,0,0,0,0\n0.1,0,0,0,0,-1,0\n")
    assert read_pulse_csv(r).dynamic_onset_s == pytest.approx(0.05)


@pytest.mark.parametrize("text,needle", [
    ("time_s,ax,ay,az,wx,wy,wz\n0,0,0,0,0,0,0\n0.1,0,0,0,0,-120,0\n", "rad/s"),  # deg/s given as rad/s
    ("time_s,ax,ay,az,wx,wy,wz\n0,0,0,0,0,0,0\n0.00001,0,0,0,0,-20,0\n", "angular acceleration"),
    ("time_s,ax,ay,az,wx,wy\n0,0,0,0,0,0\n0.1,0,0,0,0,0\n", "header"),
    ("time_s,ax,ay,az,wx,wy,wz\n0,0,0,0,0,0,0\n0.1,0,0,0,0,nan,0\n", "non-finite"),
])
def test_implausible_or_malformed_rotation_is_refused(tmp_path, text, needle):
    f = tmp_path / "bad.csv"
    f.write_text(text)
    with pytest.raises(ValueError, match=needle):
        read_pulse_csv(f)


def test_bounds_are_physical():
    assert 20.0 < OMEGA_MAX_ABS_RAD_S <= 100.0 and ALPHA_MAX_ABS_RAD_S2 >= 1e4


def test_rotation_warnings_before_the_run():
    t = np.array([0.0, 0.1, 0.2])
    p = TorsoPulse(t, np.zeros((3, 3)), omega=np.array([[0, -1.0, 0], [0, -1, 0], [0, -1, 0]]), source="s")
    err, warns = pulse_run_problems(p, 0.5)
    assert err is None and any("already turns" in w for w in warns) and any("still turning" in w for w in warns)


def test_cli_refuses_an_implausible_rotation_with_one_line_and_writes_nothing(tmp_path):
    import os
    import subprocess
    import sys

    (tmp_path / "p.csv").write_text("time_s,ax,ay,az,wx,wy,wz\n0,0,0,0,0,0,0\n0.1,0,0,0,0,-300,0\n")
    r = subprocess.run([sys.executable, "-m", "neckreflex", "simulate", "--pulse", "p.csv", "--duration", "0.05",
                        "--no-plots", "--out", "o"], cwd=tmp_path, capture_output=True, text=True, env=os.environ)
    assert r.returncode == 2, r.stderr
    lines = [x for x in r.stderr.splitlines() if x.strip()]
    assert len(lines) == 1 and "rad/s" in lines[0] and "p.csv" in lines[0]
    assert sorted(x.name for x in tmp_path.iterdir()) == ["p.csv"]


def test_cli_runs_a_rotating_pulse_and_warns_beyond_the_validity_range(tmp_path):
    import json
    import os
    import subprocess
    import sys

    t = np.round(np.arange(0, 0.051, 1e-3), 9)
    rows = ["time_s,ax,ay,az,wx,wy,wz"] + [f"{x:g},{-9.81 * math.sin(math.pi * x / 0.05):.6g},0,0,0,"
                                          f"{-15 * math.sin(math.pi * x / 0.05):.6g},0" for x in t]
    (tmp_path / "p.csv").write_text("\n".join(rows) + "\n")
    r = subprocess.run([sys.executable, "-m", "neckreflex", "simulate", "--pulse", "p.csv", "--posture", "upright",
                        "--duration", "0.05", "--no-plots", "--out", "o"], cwd=tmp_path, capture_output=True,
                       text=True, env=os.environ)
    assert r.returncode == 0, r.stderr
    assert "rad/s exceeds the model's validity range" in r.stderr
    s = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert s["loading"]["rotating"] is True and s["loading"]["peak_omega_rad_s"] == pytest.approx(15.0, rel=1e-3)


def test_scenarios_of_sweeps_and_calibration_take_the_rotation_columns(tmp_path):
    """Sweeps and calibration run scenarios (``run_scenarios``, a pulse_file); a rotating pulse
    there is the same run as alone, and differs from its translation-only part."""
    from neckreflex.experiments.runner import run_scenario, run_scenarios
    from neckreflex.experiments.scenario import Scenario

    t = np.round(np.arange(0, 0.061, 1e-3), 9)
    rows = ["time_s,ax,ay,az,wx,wy,wz"] + [f"{x:g},{-9.81 * math.sin(math.pi * x / 0.06):.6g},0,0,0,"
                                          f"{-3 * math.sin(math.pi * x / 0.06):.6g},0" for x in t]
    (tmp_path / "rot.csv").write_text("\n".join(rows) + "\n")
    (tmp_path / "plain.csv").write_text("\n".join(",".join(r.split(",")[:4]) for r in rows) + "\n")
    scns = [Scenario(posture="upright", duration_s=0.06, pulse_file=str(tmp_path / f)) for f in ("rot.csv", "plain.csv")]
    outs = dict(run_scenarios(scns, batch_size=2))
    alone = run_scenario(scns[0])
    assert np.array_equal(outs[0].result.head_cg_m, alone.result.head_cg_m)
    assert outs[0].result.meta["loading"]["rotating"] is True
    assert np.max(np.abs(outs[0].result.head_cg_m - outs[1].result.head_cg_m)) > 1e-4


@pytest.mark.parametrize("seq", ["ZYX", "XYZ", "zyx"])
def test_angle_histories_convert_to_the_angular_velocity_that_reproduces_them(seq):
    from scipy.spatial.transform import Rotation

    from neckreflex.sim.loading import omega_from_angles

    t = np.round(np.arange(0, 0.301, 1e-3), 9)
    ang = np.column_stack([0.3 * np.sin(10 * t), -4.0 * t ** 2, 0.2 * np.sin(7 * t)])
    w = omega_from_angles(t, ang, seq)
    _, _, _, R = TorsoPulse(t, np.zeros_like(ang), omega=w).frame_table(600, DT)
    R0 = Rotation.from_euler(seq, ang[0])
    for k in (200, 400, 600):  # t = 0.1, 0.2, 0.3 s
        expected = (R0.inv() * Rotation.from_euler(seq, ang[k // 2])).as_matrix()
        assert np.max(np.abs(R[k] - expected)) < 1e-5


def test_a_single_axis_angle_ramp_is_a_constant_rate():
    from neckreflex.sim.loading import omega_from_angles

    t = np.linspace(0.0, 0.2, 21)
    ang = np.zeros((21, 3))
    ang[:, 1] = -math.radians(10) * t / 0.2  # T1 flexion by 10° at a constant rate
    w = omega_from_angles(t, ang, "ZYX")
    assert np.allclose(w, [[0.0, -math.radians(10) / 0.2, 0.0]] * 21, atol=1e-12)
    with pytest.raises(ValueError, match="angle sequence"):
        omega_from_angles(t, ang, "ZZX")
