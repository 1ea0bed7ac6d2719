"""The step loop and the loadings, on a tiny analytic plant (no MuJoCo; the few tests that compare
with the batch engine use the package plant, as they say)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from neckreflex.analysis.kinematics import (
    anatomical_angles,
    local_frame,
    rotation_vector,
    signed_peak,
    to_local,
)
from neckreflex.control import ControllerConfig, ReflexController
from neckreflex.control.parts import default_parts
from neckreflex.sim.loading import TorsoPulse, TransverseGravity, UprightGravity, read_pulse_csv
from neckreflex.sim.loop import SimulationDiverged, simulate


def rot_y(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


class PendulumPlant:
    """A rigid head on a massless rod pivoting at T1 in the x–z plane (J211), damped.

    Exact enough for loop tests: the head angle φ obeys I φ'' = m g_x r cos φ − c φ' and
    the 'muscle' lengths are distances from the head to fixed points on the torso.
    """

    def __init__(self, dt=5e-4, nan_at=None):
        self.dt = dt
        self.parts = default_parts()
        self.r = 0.15
        rng = np.random.default_rng(0)
        self.anchors = rng.normal(0, 0.05, (self.parts.n_parts, 3)) + np.array([0, 0, 0.05])
        self.nan_at = nan_at
        self.support_steps = 0
        self.activation_log = []
        self.reset()

    def reset(self):
        self.phi = 0.0
        self.om = 0.0
        self.time = 0.0
        self.g = np.zeros(3)
        self.support = False
        self.a = np.zeros(self.parts.n_parts)

    def set_gravity(self, g):
        self.g = np.asarray(g, float)

    def set_head_support(self, on):
        self.support = on

    def set_activations(self, a):
        self.a = np.array(a)
        self.activation_log.append(self.a.copy())

    def step(self):
        if self.support:
            self.support_steps += 1
        else:
            acc = (self.g[0] * math.cos(self.phi) + self.g[2] * math.sin(self.phi)) / self.r - 20.0 * self.om
            acc -= 50.0 * float(np.mean(self.a)) * self.phi  # activation stiffens
            self.om += acc * self.dt
            self.phi += self.om * self.dt
        self.time += self.dt
        if self.nan_at is not None and self.time >= self.nan_at:
            self.phi = float("nan")

    def head_cg(self):
        # phi > 0: head falls forward (+x) and down (+z)
        return np.array([self.r * math.sin(self.phi), 0.0, -self.r * math.cos(self.phi)])

    def head_neck_vector(self):
        return self.head_cg()

    def part_lengths(self):
        return np.linalg.norm(self.anchors - self.head_cg(), axis=1)

    def part_velocities(self):
        h = self.head_cg()
        v = self.r * self.om * np.array([math.cos(self.phi), 0.0, math.sin(self.phi)])
        d = h - self.anchors
        return d @ v / np.linalg.norm(d, axis=1)

    def body_rotation(self, name):
        return rot_y(-self.phi)  # forward fall = flexion = negative ry

    def body_position(self, name):
        return np.zeros(3) if name == "torso" else 0.5 * self.head_cg()


def make_ctl(mode="KMLF", dt=5e-4):
    return ReflexController(ControllerConfig(mode=mode, a_min=0.03), dt=dt)


def test_loop_records_from_onset_and_holds_support():
    plant = PendulumPlant()
    res = simulate(plant, make_ctl(), TransverseGravity(0.0), 0.05, support_s=0.01, record_dt_s=1e-3)
    assert res.time_s[0] == 0.0
    assert res.time_s[-1] == pytest.approx(0.05)
    assert len(res.time_s) == 51
    assert plant.support_steps == 20  # 10 ms at 0.5 ms
    assert res.support_s == pytest.approx(0.01)
    # the head falls forward under anterior loading
    assert res.head_cg_m[-1, 0] > res.head_cg_m[0, 0] + 1e-3
    assert np.all(np.isfinite(res.activations))


def test_onset_activation_is_the_tone_and_first_step_uses_it():
    plant = PendulumPlant()
    ctl = make_ctl()
    simulate(plant, ctl, TransverseGravity(0.0), 0.01, support_s=0.0)
    lo = 0.03 * ctl.tuning.part_weights(ControllerConfig().alpha_initial_deg)
    np.testing.assert_allclose(plant.activation_log[0], np.minimum(lo, 1.0))


def test_passive_mode_gives_zero_activation():
    res = simulate(PendulumPlant(), make_ctl("passive"), TransverseGravity(0.0), 0.02)
    assert np.all(res.activations == 0.0)


def test_divergence_names_time_and_quantity():
    with pytest.raises(SimulationDiverged, match=r"diverged at t = [0-9.]+ ms: (head CG position|head-neck vector) is not finite"):
        simulate(PendulumPlant(nan_at=0.0101), make_ctl(), TransverseGravity(0.0), 0.05)


def test_implausible_displacement_is_divergence():
    with pytest.raises(SimulationDiverged, match="exceeds"):
        simulate(PendulumPlant(), make_ctl("passive"), TransverseGravity(0.0, g=2000.0), 0.2,
                 max_head_displacement_m=0.05)


def test_bad_durations():
    with pytest.raises(ValueError, match="duration_s"):
        simulate(PendulumPlant(), make_ctl(), TransverseGravity(0.0), -1.0)
    with pytest.raises(ValueError, match="support_s"):
        simulate(PendulumPlant(), make_ctl(), TransverseGravity(0.0), 0.1, support_s=-0.1)


# ---- loadings ---------------------------------------------------------------------------------

def test_transverse_gravity_direction():
    np.testing.assert_allclose(TransverseGravity(0.0).field(0), [9.81, 0, 0], atol=1e-12)
    np.testing.assert_allclose(TransverseGravity(90.0).field(0), [0, 9.81, 0], atol=1e-12)
    np.testing.assert_allclose(TransverseGravity(-135.0).field(0), 9.81 * np.array([-1, -1, 0]) / math.sqrt(2), atol=1e-12)
    np.testing.assert_allclose(UprightGravity().field(3.0), [0, 0, 9.81])


def test_pulse_is_dalembert_field_and_zero_outside():
    p = TorsoPulse(np.array([0.0, 0.1, 0.2]), np.array([[0, 0, 0], [-100.0, 0, 0], [0, 0, 0]]))
    # braking: torso decelerates (a_x < 0) -> head pushed forward (+x) in the torso frame
    np.testing.assert_allclose(p.field(0.1), [100.0, 0, 9.81])
    np.testing.assert_allclose(p.field(0.05), [50.0, 0, 9.81])
    np.testing.assert_allclose(p.field(0.5), [0, 0, 9.81])


def test_pulse_csv_errors(tmp_path):
    f = tmp_path / "p.csv"
    f.write_text("time,ax,ay,az\n0,0,0,0\n")
    with pytest.raises(ValueError, match="header"):
        read_pulse_csv(f)
    f.write_text("time_s,ax,ay,az\n0,0,0,0\n0.1,x,0,0\n")
    with pytest.raises(ValueError, match="line 3: non-numeric"):
        read_pulse_csv(f)
    f.write_text("time_s,ax,ay,az\n0,0,0,0\n0.1,nan,0,0\n")
    with pytest.raises(ValueError, match="line 3: non-finite"):
        read_pulse_csv(f)
    f.write_text("time_s,ax,ay,az\n0,0,0,0\n0.0,1,0,0\n")
    with pytest.raises(ValueError, match="strictly increasing"):
        read_pulse_csv(f)
    with pytest.raises(ValueError, match="not found"):
        read_pulse_csv(tmp_path / "missing.csv")
    f.write_text("time_s,ax_g,ay_g,az_g\n0,0,0,0\n0.1,-1,0,0\n")
    np.testing.assert_allclose(read_pulse_csv(f, gravity=(0, 0, 0)).field(0.1), [9.81, 0, 0])


# ---- kinematics helpers ------------------------------------------------------------------------

def test_local_frame_is_right_handed_and_x_along_load():
    for d in (0.0, 37.0, 90.0, -135.0):
        F = local_frame(d)
        np.testing.assert_allclose(F @ F.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(F) == pytest.approx(1.0)
        np.testing.assert_allclose(to_local(TransverseGravity(d).field(0)[None], d)[0], [9.81, 0, 0], atol=1e-12)


def test_rotation_sign_conventions():
    # +ry in J211 (x anterior, y right, z inferior) moves the nose (+x) towards -z: extension
    R = rot_y(math.radians(10))
    nose = R @ np.array([1.0, 0, 0])
    assert nose[2] < 0
    rv = np.degrees(rotation_vector(R))
    np.testing.assert_allclose(rv, [0, 10, 0], atol=1e-9)
    np.testing.assert_allclose(anatomical_angles(rv), [-10, 0, 0], atol=1e-9)  # flexion = -ry


def test_signed_peak_keeps_sign():
    v, t = signed_peak(np.array([0.0, 2.0, -5.0, 1.0]), np.array([0.0, 1.0, 2.0, 3.0]))
    assert (v, t) == (-5.0, 2.0)


# ---- the Loading protocol and the run's phases -----------------------------------------------

class _FieldOnly:
    """A user-made loading that gives only field(t): no declared onset, tone field, ..."""

    def field(self, t):
        return np.array([9.81, 0.0, 0.0])


def test_loading_lacking_members_fails_before_the_first_step():
    plant = PendulumPlant()
    plant.time = -1.0  # reset() would set it to 0
    with pytest.raises(TypeError, match=r"'_FieldOnly' is not a loading: it lacks field_table, frame_table, "
                                        r"constant, rotating, dynamic_onset_s, tone_field"):
        simulate(plant, make_ctl(), _FieldOnly(), 0.05, support_s=0.01)
    assert plant.time == -1.0 and plant.support_steps == 0 and plant.activation_log == []


def test_loading_lacking_members_fails_in_the_batch_engine_too():
    # (the package plant: the batch engine runs no other)
    from neckreflex.sim.batch import Job, PlantPool, simulate_many

    (i, got), = simulate_many([Job(make_ctl(), _FieldOnly(), 0.05)], kernels="numba", support_cache={},
                              pool=PlantPool())
    assert i == 0 and isinstance(got, TypeError) and "it lacks field_table" in str(got)


def test_simulate_is_its_phases_in_order():
    """set_up, support_phase, onset and the recording, called one by one, give simulate's run."""
    from neckreflex.sim import loop
    from neckreflex.sim.timeline import timeline

    loading = TorsoPulse(np.array([0.0, 0.004, 0.01, 0.05]), np.array([[0, 0, 0], [0, 0, 0], [-30.0, 0, 0], [0, 0, 0]]),
                         gravity=(1.0, 0.0, 9.81))  # a tilted posture field: the tone opposes its moment
    ref = simulate(PendulumPlant(), make_ctl(), loading, 0.03, support_s=0.005, record_dt_s=1.5e-3)
    plant, ctl = PendulumPlant(), make_ctl()
    tl = timeline(plant.dt, 0.03, loading, support_s=0.005, record_dt_s=1.5e-3)
    start = loop.set_up(plant, ctl, loading, tl)
    # the field tips the head forward (+x, beta = 0): alpha = beta + 180° recruits what opposes it
    assert start.alpha_onset == 180.0 and start.onset_kw == {"alpha_onset_deg": 180.0}
    assert loop.support_phase(plant, loading, tl, start) is False and plant.support_steps == 10
    a = loop.onset(plant, ctl, tl, start)
    res = loop._record_run(plant, ctl, loading, tl, a, 0.4, None)
    res.meta = loop.run_meta(ctl, tl, start, False)
    assert len(res.time_s) == tl.n_samples == 21 and ref.meta == res.meta
    assert ref.meta["mlf_arming_time_s"] == 0.004
    for f in ("time_s", "head_cg_m", "theta_rad", "alpha_deg", "u_K", "activations", "gravity_m_s2"):
        np.testing.assert_array_equal(getattr(res, f), getattr(ref, f), err_msg=f)


def test_a_run_shorter_than_half_a_step_is_its_onset_sample_in_both_engines():
    """duration < dt/2: zero steps, one sample (k = 0); the batch engine ends it at its onset
    (its compiled sensors agree with the reference to round-off)."""
    from neckreflex.model.plant import Plant
    from neckreflex.sim.batch import Job, PlantPool, simulate_many

    loading = TorsoPulse(np.array([0.0, 0.1]), np.array([[-3.0, 0, 0], [0, 0, 0]]))
    ref = simulate(Plant(), make_ctl(), loading, 2e-4, support_s=1e-3)
    (_, got), = simulate_many([Job(make_ctl(), loading, 2e-4, support_s=1e-3)], kernels="numba",
                              support_cache={}, pool=PlantPool())
    assert ref.time_s.tolist() == [0.0] and got.time_s.tolist() == [0.0]
    np.testing.assert_array_equal(ref.gravity_m_s2, [[3.0, 0.0, 9.81]])
    np.testing.assert_array_equal(got.gravity_m_s2, ref.gravity_m_s2)
    # the compiled path: the reference to the documented round-off bound (test_batch_engine.py)
    for f, bound in (("head_cg_m", 1e-9), ("theta_rad", 1e-8), ("alpha_deg", 1e-4), ("activations", 1e-7),
                     ("qpos", 1e-8)):
        np.testing.assert_allclose(getattr(got, f), getattr(ref, f), rtol=0, atol=bound, err_msg=f)
    assert got.meta == ref.meta
