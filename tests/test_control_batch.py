"""The batched controller (control/batch.py, compiled) equals ReflexController row by row, bit for bit."""

from __future__ import annotations

import math

import numpy as np
import pytest

from neckreflex.control import ControllerConfig, ReflexController
from neckreflex.control.batch import BatchReflexController, available, structure

DT = 5e-4
pytestmark = pytest.mark.skipif(not available(), reason="the compiled step needs numba (NUMBA_DISABLE_JIT unset)")


def _inputs(seed: int, n_steps: int, n: int = 188):
    """A head drop-like deviation turning direction, lengths and velocities of a smooth stretch."""
    rng = np.random.default_rng(seed)
    h0 = np.array([0.03, 0.0, -0.17]) + 0.002 * rng.standard_normal(3)
    t = np.arange(n_steps + 1) * DT
    az = np.radians(rng.uniform(-180, 180) + 200.0 * t / t[-1])
    r = 0.5 * 9.81 * t**2 * rng.uniform(0.5, 1.5)
    H = h0 + np.stack([r * np.cos(az), r * np.sin(az), 0.2 * r], axis=1)
    L0 = 0.05 + 0.15 * (np.arange(n) % 94) / 94.0
    ph = rng.uniform(0, 2 * np.pi, n)
    L = L0 + 0.004 * np.sin(20 * t[:, None] + ph)
    V = 0.08 * np.cos(20 * t[:, None] + ph)
    return t, H, L, V


CASES = {
    "KMLF": [dict(mode="KMLF"), dict(mode="KMLF", k_theta=2.1, a_min=0.05, k_L_per_m=300.0),
             dict(mode="KMLF", T_ne_s=0.02, k_thetadot_s=0.9, alpha_initial_deg=0.0)],
    "KF": [dict(mode="KF"), dict(mode="KF", beta_threshold_m=0.01, a_min=0.0)],
    "MLF": [dict(mode="MLF"), dict(mode="MLF", length_feedback="strain", k_Ldot_s_per_m=0.1)],
    "passive": [dict(mode="passive"), dict(mode="passive", a_min=0.05)],
    "follow": [dict(mode="KMLF", tone_pattern="follow"), dict(mode="KMLF", tone_pattern="follow", a_min=0.02)],
    "excitation": [dict(mode="KMLF", T_na_act_s=0.02)],
    # the KF formulations of SPEC §3.4 (ControllerConfig.kf_formulation)
    "antagonist": [dict(mode="KMLF", kf_formulation="antagonist"),
                   dict(mode="KMLF", kf_formulation="antagonist", k_thetadot_s=0.9)],
    "antagonist_KF": [dict(mode="KF", kf_formulation="antagonist", k_thetadot_s=0.9)],
    "vector": [dict(mode="KMLF", kf_formulation="vector"),
               dict(mode="KMLF", kf_formulation="vector", k_theta=0.7, k_thetadot_s=0.3, beta_threshold_m=0.002)],
    "vector_KF": [dict(mode="KF", kf_formulation="vector", k_theta=1.24, k_thetadot_s=0.167)],
}


@pytest.mark.parametrize("case", sorted(CASES))
@pytest.mark.parametrize("output", ["activation", "excitation", "neural"])
def test_rows_equal_single_controllers(case, output):
    cfgs = [ControllerConfig(**c) for c in CASES[case]]
    B = len(cfgs) + 1  # one row more: a second run joins row 0 later (rows join at any time)
    n_steps = 700
    singles = [ReflexController(c, DT, output=output) for c in cfgs] + [ReflexController(cfgs[0], DT, output=output)]
    batch = BatchReflexController(singles[0], B)
    assert all(structure(s) == batch.key for s in singles)
    data = [_inputs(seed, n_steps) for seed in range(B)]
    start = [0, 0, 0, 0][:B]
    start[-1] = 137  # the last row starts later, from its own onset
    arm = {1: 50} if B > 2 else {}  # row 1: MLF armed late (a static load first)
    for r in range(B):
        if start[r] == 0:
            t, H, L, V = data[r]
            a0 = singles[r].reset(0.0, H[0], L[0], mlf_armed=r not in arm, alpha_onset_deg=[None, 180.0, -45.0, 90.0][r])
            np.testing.assert_array_equal(batch.reset_row(r, singles[r]), a0)
    H_b = np.zeros((B, 3))
    L_b = np.zeros((B, 188))
    V_b = np.zeros((B, 188))
    for g in range(1, n_steps + 1):
        for r in range(B):
            k = g - start[r]
            t, H, L, V = data[r]
            kk = max(k, 0)
            H_b[r], L_b[r], V_b[r] = H[kk] + (0.0 if k > 0 else 1e-3), L[kk], V[kk]
        for r, k_arm in arm.items():
            if g - start[r] == k_arm:
                singles[r].arm_mlf(data[r][0][k_arm], data[r][2][k_arm])
                batch.arm_row(r, singles[r])
        A = batch.step(H_b, L_b, V_b)
        for r in range(B):
            k = g - start[r]
            if k < 0:
                continue
            if k == 0:  # this row's onset now: reset it (the step just taken is ignored)
                t, H, L, V = data[r]
                singles[r] = ReflexController(cfgs[0], DT, output=output)
                a0 = singles[r].reset(0.0, H[0], L[0])
                batch.reset_row(r, singles[r])
                continue
            t, H, L, V = data[r]
            a = singles[r].step(t[k], H[k], L[k], V[k])
            np.testing.assert_array_equal(A[r], a, err_msg=f"row {r} step {k}")
            assert batch.theta_rad[r] == singles[r].theta_rad
            assert batch.alpha_deg[r] == singles[r].alpha_deg
            assert batch.alpha_K_deg[r] == singles[r].alpha_K_deg
            assert float(batch.u_K[r]) == singles[r].u_K


def test_structure_mismatch_refused():
    b = BatchReflexController(ReflexController(ControllerConfig(mode="KMLF"), DT), 2)
    with pytest.raises(ValueError, match="structure"):
        other = ReflexController(ControllerConfig(mode="KF"), DT)
        other.reset(0.0, [0.03, 0, -0.17], np.full(188, 0.1))
        b.reset_row(0, other)
    with pytest.raises(ValueError, match="structure"):
        other = ReflexController(ControllerConfig(mode="KMLF", delay_ML_s=0.02), DT)
        other.reset(0.0, [0.03, 0, -0.17], np.full(188, 0.1))
        b.reset_row(0, other)


def test_subnormal_flush_per_row():
    """The reference flushes |N| < 1e-200 to 0 every 1024 of its own steps; so does each row."""
    cfg = ControllerConfig(mode="KMLF", a_min=0.0)
    s = ReflexController(cfg, DT)
    b = BatchReflexController(s, 1)
    h, L = np.array([0.03, 0.0, -0.17]), np.full(188, 0.1)
    s.reset(0.0, h, L)
    s.state.N_e[:5] = 1e-250
    s.state.N_a[:5] = 1e-250
    b.reset_row(0, s)
    for k in range(1, 1030):
        a = s.step(k * DT, h, L, np.zeros(188))
        A = b.step(h[None], L[None], np.zeros((1, 188)))
        np.testing.assert_array_equal(A[0], a)
    assert not math.isnan(A[0, 0])
