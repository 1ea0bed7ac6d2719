"""Loop rules of SPEC §3.2/§3.3: MLF armed only by dynamic loading, a tone floor that never jumps."""

import math

import numpy as np
import pytest

from neckreflex.control import ControllerConfig, ReflexController, TuningTable
from neckreflex.sim.loading import TorsoPulse, TransverseGravity, UprightGravity

DT = 5e-4
H0 = np.array([0.03, 0.0, -0.17])
L0 = 0.05 + 0.15 * (np.arange(188) % 94) / 94.0
ZERO = np.zeros(188)
TABLE = TuningTable.load()


# ---------------------------------------------------------------- MLF arming (controller)
def test_unarmed_mlf_contributes_nothing_and_arming_takes_l0_then():
    ctl = ReflexController(ControllerConfig(mode="MLF", a_min=0.0), DT)
    ctl.reset(0.0, H0, L0, mlf_armed=False)
    assert not ctl.mlf_armed
    stretch = 2e-3
    for k in range(1, 101):  # 50 ms lengthened by 2 mm and lengthening: no MLF while unarmed
        a = ctl.step(k * DT, H0, L0 + stretch, np.full(188, 0.05))
        assert not ctl.u_ML.any() and not a.any()
    L_arm = L0 + stretch
    ctl.arm_mlf(101 * DT, L_arm)  # L0 is the length at arming, not at reset
    assert ctl.mlf_armed and ctl.state.mlf_arming_time == pytest.approx(101 * DT)
    n_ml = ctl.n_ML
    dL = 1e-4
    for j in range(n_ml + 1):  # the first MLF excitation arrives T_ML after arming
        ctl.step((101 + j) * DT, H0, L_arm + dL, np.full(188, 0.01))
        if j < n_ml:
            assert not ctl.u_ML.any()
    np.testing.assert_allclose(ctl.u_ML, 500 * dL + 0.05 * 0.01, rtol=1e-12)
    with pytest.raises(RuntimeError, match="already armed"):
        ctl.arm_mlf(0.2, L_arm)


def test_reset_arms_by_default():
    ctl = ReflexController(ControllerConfig(mode="MLF", a_min=0.0, delay_ML_s=0.0), DT)
    ctl.reset(0.0, H0, L0)
    assert ctl.mlf_armed
    ctl.step(DT, H0, L0 + 1e-3, ZERO)
    assert ctl.u_ML == pytest.approx(np.full(188, 0.5))


# ---------------------------------------------------------------- onset events as data
def test_loadings_declare_their_dynamic_onset():
    assert TransverseGravity(0.0).dynamic_onset_s == 0.0  # support released at t = 0
    assert UprightGravity().dynamic_onset_s is None  # static gravity never arms MLF
    t = np.array([0.0, 0.05, 0.06, 0.10, 0.2])
    acc = np.zeros((5, 3))
    acc[2:4, 0] = [-20.0, -40.0]
    assert TorsoPulse(t, acc).dynamic_onset_s == pytest.approx(0.05)  # non-zero right after 50 ms
    acc2 = np.zeros((5, 3))
    acc2[0, 2] = 1.0
    assert TorsoPulse(t + 0.03, acc2).dynamic_onset_s == pytest.approx(0.03)  # record starts non-zero
    assert TorsoPulse(t, np.zeros((5, 3))).dynamic_onset_s is None
    # the posture's field, whose moment the tone opposes (SPEC 3.3): gravity upright, none lying
    assert UprightGravity().tone_field.tolist() == [0.0, 0.0, 9.81]
    assert TransverseGravity(0.0).tone_field is None
    assert TorsoPulse(t, acc).tone_field.tolist() == [0.0, 0.0, 9.81]
    assert TorsoPulse(t, acc, gravity=(0.0, 0.0, 0.0)).tone_field is None


class _Plant:
    """Kinematic stand-in: parts lengthen at a constant rate; the head never moves."""

    dt = DT

    def __init__(self):
        self.k = 0

    def reset(self):
        self.k = 0

    def set_gravity(self, g):
        pass

    def set_head_support(self, on):
        pass

    def set_activations(self, a):
        pass

    def step(self):
        self.k += 1

    def head_neck_vector(self):
        return H0.copy()

    def part_lengths(self):
        return L0 + 1e-3 * self.k * DT  # 1 mm/s

    def part_velocities(self):
        return np.full(188, 1e-3)

    def head_cg(self):
        return H0.copy()

    def body_rotation(self, name):
        return np.eye(3)

    def body_position(self, name):
        return np.zeros(3)


@pytest.mark.parametrize("loading, armed_at", [
    (TransverseGravity(0.0), 0.0),  # head drop: at the release
    (UprightGravity(), None),  # upright: never
    (TorsoPulse(np.array([0.0, 0.04, 0.05, 0.2]), np.array([[0, 0, 0], [0, 0, 0], [-30.0, 0, 0], [0, 0, 0]]),
                gravity=(0.0, 0.0, 0.0)), 0.04),  # pulse: at its start
])
def test_loop_arms_mlf_at_the_declared_onset(loading, armed_at):
    from neckreflex.sim.loop import simulate

    ctl = ReflexController(ControllerConfig(mode="MLF", a_min=0.0, delay_ML_s=0.0), DT)
    res = simulate(_Plant(), ctl, loading, 0.1, record_dt_s=DT)
    assert res.meta["mlf_arming_time_s"] == armed_at
    act = res.activations.max(axis=1)
    if armed_at is None:
        assert not act.any()  # lengthening for 100 ms and MLF stays silent
        assert not ctl.mlf_armed
    else:
        i = int(round(armed_at / DT))
        assert not act[: i + 1].any() and act[i + 5] > 0
        # L0 was taken at the arming instant: u_ML = k_L (L - L0_arm) + k_Ldot Ldot
        t_end = res.time_s[-1]
        np.testing.assert_allclose(ctl.u_ML, 500 * 1e-3 * (t_end - armed_at) + 0.05 * 1e-3, rtol=1e-9)


# ---------------------------------------------------------------- tone floor through the dynamics
def _max_rate(T1, T2):
    """Largest dN_a/dt of the cascade dN_e/dt = (u−N_e)/T1, dN_a/dt = (N_e−N_a)/T2 per unit step
    of u (closed form: (e^{−t/T1} − e^{−t/T2})/(T1 − T2), maximal at t* = T1T2 ln(T1/T2)/(T1−T2))."""
    ts = T1 * T2 * math.log(T1 / T2) / (T1 - T2)
    return (math.exp(-ts / T1) - math.exp(-ts / T2)) / (T1 - T2)


@pytest.mark.parametrize("mode", ["KF", "MLF", "KMLF"])
def test_tone_floor_keeps_its_onset_pattern_when_alpha_flips(mode):
    """SPEC 3.3 (revised): the floor's pattern w(alpha_onset) is set at onset and never follows
    alpha(t); alpha itself (the KF load sharing) does follow the head."""
    cfg = ControllerConfig(mode=mode, a_min=0.05, k_theta=0.0, k_thetadot_s=0.0, k_L_per_m=0.0,
                           k_Ldot_s_per_m=0.0)  # only the tone floor acts
    ctl = ReflexController(cfg, DT)
    a0 = ctl.reset(0.0, H0, L0, alpha_onset_deg=180.0)
    lo = 0.05 * TABLE.part_weights(180.0)
    np.testing.assert_allclose(a0, lo, rtol=1e-12)
    for k in range(1, 801):  # the head crosses its start back and forth: alpha flips 0 <-> 180
        dx = 1e-3 if (k // 50) % 2 == 0 else -1e-3
        a = ctl.step(k * DT, H0 + [dx, 0, 0], L0, ZERO)
        assert ctl.alpha_deg == (180.0 if dx > 0 else 0.0)
        np.testing.assert_allclose(a, lo, rtol=1e-12, atol=1e-15)
    # another posture's onset pattern (the flexor one) is a different floor, kept the same way
    a1 = ctl.reset(0.0, H0, L0, alpha_onset_deg=0.0)
    np.testing.assert_allclose(a1, 0.05 * TABLE.part_weights(0.0), rtol=1e-12)
    assert np.abs(a1 - lo).max() > 0.02
    with pytest.raises(ValueError, match="alpha_onset_deg"):
        ctl.reset(0.0, H0, L0, alpha_onset_deg=math.nan)


def test_upright_onset_alpha_is_the_gravity_opposing_pattern():
    """Upright, the head CG in front of T1: gravity tips the head forward (beta = 0), so the
    pattern opposing it is alpha = 180 deg, the extensor pattern (SPEC 3.3); the loop passes it."""
    from neckreflex.control import gravity_opposing_alpha_deg
    from neckreflex.sim.loop import simulate

    g = np.array([0.0, 0.0, 9.81])
    assert gravity_opposing_alpha_deg(H0, g) == pytest.approx(180.0)
    assert gravity_opposing_alpha_deg(H0 * [-1, 1, 1], g) == pytest.approx(0.0)  # CG behind T1
    assert gravity_opposing_alpha_deg([0.0, 0.03, -0.17], g) == pytest.approx(-90.0)  # CG right
    assert gravity_opposing_alpha_deg([0.0, 0.0, -0.17], g) is None  # no tipping moment
    ctl = ReflexController(ControllerConfig(mode="KF", a_min=0.05, alpha_initial_deg=45.0), DT)
    res = simulate(_Plant(), ctl, UprightGravity(), 0.01, record_dt_s=DT)
    assert res.meta["alpha_onset_deg"] == pytest.approx(180.0)
    np.testing.assert_allclose(res.activations[0], 0.05 * TABLE.part_weights(180.0), rtol=1e-12)
    # lying on a support: the controller's documented neutral choice (alpha_initial_deg)
    res = simulate(_Plant(), ctl, TransverseGravity(0.0), 0.01, record_dt_s=DT)
    assert res.meta["alpha_onset_deg"] == pytest.approx(45.0)


@pytest.mark.parametrize("mode", ["KF", "MLF", "KMLF"])
def test_alpha_flip_moves_no_activation_faster_than_the_dynamics(mode):
    """The earlier rule, kept as tone_pattern = "follow": a floor that follows alpha(t - T_K)
    still reaches the muscles only through the activation dynamics."""
    cfg = ControllerConfig(mode=mode, a_min=0.05, k_theta=0.0, k_thetadot_s=0.0, k_L_per_m=0.0,
                           k_Ldot_s_per_m=0.0, tone_pattern="follow")  # only the tone floor acts
    ctl = ReflexController(cfg, DT)
    ctl.reset(0.0, H0, L0)
    a_prev = None
    for k in range(1, 201):  # head 1 mm anterior: alpha = 180 (the initial one)
        a_prev = ctl.step(k * DT, H0 + [1e-3, 0, 0], L0, ZERO)
    assert ctl.alpha_deg == 180.0
    lo_old = 0.05 * TABLE.part_weights(180.0)
    np.testing.assert_allclose(a_prev, lo_old, rtol=1e-12)
    lo_new = 0.05 * TABLE.part_weights(0.0)
    step = np.abs(lo_new - lo_old)
    assert step.max() > 0.02  # the flip moves the floor of some parts by more than 2 %MVC
    bound = max(_max_rate(cfg.T_ne_s, cfg.T_na_act_s), _max_rate(cfg.T_ne_s, cfg.T_na_deact_s))
    rates = []
    for k in range(201, 801):  # head 1 mm posterior: alpha flips to 0 in one step
        a = ctl.step(k * DT, H0 - [1e-3, 0, 0], L0, ZERO)
        assert ctl.alpha_deg == 0.0
        if k <= 200 + ctl.n_K:  # the floor follows alpha T_K later: nothing moves before
            np.testing.assert_array_equal(a, a_prev)
        rates.append(np.abs(a - a_prev) / DT)
        a_prev = a
    rates = np.array(rates)
    # no part faster than the two-stage dynamics allow for its own floor step (1 % for the
    # discrete hold of stage 2); the old rule (floor = a_min w(current alpha)) jumped by `step`
    assert np.all(rates <= bound * step * 1.01 + 1e-12)
    assert rates.max() > 0.5 * bound * step.max()  # and it does move, with those dynamics
    # after 300 ms the new floor is reached up to the slow tail (e^(-300/40) x cascade gain ~ 0.4 %)
    np.testing.assert_allclose(a, lo_new, atol=1e-2 * step.max())
