"""Isometric strength (SPEC §4.4): closed form, symmetry, signs."""

import numpy as np
import pytest

from neckreflex.model.strength import J211_TO_ANAT, strength, unit_moments_from_paths


def test_single_straight_muscle_closed_form():
    P = np.array([0.0, 0.0, 0.0])
    o = np.array([0.05, 0.02, 0.03])  # torso (J211: anterior, right, inferior)
    i = np.array([0.02, 0.01, -0.10])  # upper body
    U = unit_moments_from_paths([[np.array([o, i])]], [[[True, False]]], P)
    F = 80.0
    u = (o - i) / np.linalg.norm(o - i)
    expected = J211_TO_ANAT @ np.cross(i - P, F * u)
    np.testing.assert_allclose(U[0] * F, expected, rtol=1e-12)
    # an anterior muscle pulling the head down-forward flexes
    assert expected[0] > 0


def test_internal_segments_cancel():
    P = np.zeros(3)
    pts = np.array([[0.01, 0, -0.05], [0.03, 0.01, -0.12]])
    U = unit_moments_from_paths([[pts]], [[[False, False]]], P)
    np.testing.assert_allclose(U, 0.0)
    # a two-element series part: only the torso-crossing element counts
    lower = np.array([[0.05, 0.0, 0.02], [0.05, 0.0, -0.05]])
    upper = np.array([[0.05, 0.0, -0.05], [0.07, 0.0, -0.09]])
    U2 = unit_moments_from_paths([[lower, upper]], [[[True, False], [False, False]]], P)
    U1 = unit_moments_from_paths([[lower]], [[[True, False]]], P)
    np.testing.assert_allclose(U2, U1)


@pytest.fixture(scope="module")
def result():
    return strength()


def test_signs_and_mirror(result):
    ex = result["exertions"]
    assert ex["flexion"]["moment_Nm"] > 0
    assert ex["extension"]["moment_Nm"] > 0
    assert ex["flexion"]["anatomical_vector_Nm"]["flexion"] > 0
    assert ex["extension"]["anatomical_vector_Nm"]["flexion"] < 0
    r, l_ = ex["lateral_bending_right"], ex["lateral_bending_left"]
    assert r["anatomical_vector_Nm"]["lateral_bending"] > 0
    np.testing.assert_allclose(l_["anatomical_vector_Nm"]["lateral_bending"],
                               -r["anatomical_vector_Nm"]["lateral_bending"], rtol=1e-9)
    np.testing.assert_allclose(l_["anatomical_vector_Nm"]["axial_rotation"],
                               -r["anatomical_vector_Nm"]["axial_rotation"], atol=1e-9)
    # symmetric exertions have no off-axis lateral/axial components
    assert abs(ex["flexion"]["anatomical_vector_Nm"]["lateral_bending"]) < 1e-9
    assert abs(ex["extension"]["anatomical_vector_Nm"]["axial_rotation"]) < 1e-9


def test_synergy_directions(result):
    syn = result["synergy"]
    assert syn["flexors_alpha_0"]["anatomical_vector_Nm"]["flexion"] > 0
    assert syn["extensors_alpha_180"]["anatomical_vector_Nm"]["flexion"] < 0


def test_json_able(result):
    import json

    json.dumps(result)


def test_kf_recruited_moment_opposes_load_every_direction():
    """SPEC §3.3 on the real plant: F_max·w(φ_load + 180°) at neutral opposes the load moment."""
    from neckreflex.model.plant import Plant
    from neckreflex.model.strength import plant_unit_moments, _tuning_part_weights

    p = Plant()
    U, P = plant_unit_moments(p)
    fmax = np.zeros(188)
    fmax[p.info.elem_part] = p.info.elem_fmax
    M = U * fmax[:, None]
    r = p.head_cg() - P
    for phi in range(-180, 180, 15):
        ph = np.radians(phi)
        load = J211_TO_ANAT @ np.cross(r, 4.42 * 9.81 * np.array([np.cos(ph), np.sin(ph), 0.0]))
        alpha = (phi + 360) % 360 - 180  # φ_pert = φ_load + 180°, wrapped
        w, _ = _tuning_part_weights(float(alpha), p.parts)
        muscle = (M * w[:, None]).sum(axis=0)
        assert load @ muscle < 0, (phi, load, muscle)


def test_four_directions_and_keys(result):
    for k in ("flexion_Nm", "extension_Nm", "lateral_bending_Nm", "axial_rotation_Nm"):
        assert result[k] > 0, k
    ex = result["exertions"]
    r, l_ = ex["axial_rotation_right"], ex["axial_rotation_left"]
    np.testing.assert_allclose(l_["moment_Nm"], r["moment_Nm"], rtol=1e-9)
    np.testing.assert_allclose(l_["anatomical_vector_Nm"]["lateral_bending"],
                               -r["anatomical_vector_Nm"]["lateral_bending"], atol=1e-9)
    assert set(result["within_vasavada_2001_1sd"]) == {"flexion", "extension", "lateral_bending",
                                                       "axial_rotation"}


def test_shares_add_up(result):
    for name, e in result["exertions"].items():
        by = e["by_muscle"]
        assert sum(d["share"] for d in by.values()) == pytest.approx(1.0, abs=1e-9), name
        assert sum(d["moment_Nm"] for d in by.values()) == pytest.approx(e["moment_Nm"], rel=1e-9)
        assert sum(d["n_parts"] for d in by.values()) == e["n_agonists"]


def test_axial_rotation_agonists_anatomical(result):
    """Textbook actions: sternocleidomastoid and upper trapezius turn the face to the opposite
    side, splenius capitis (its thoracic parts; the cervical ones are inside the locked body)
    to the same side."""
    right = set(result["exertions"]["axial_rotation_right"]["agonists"])
    for part in ("sternocleidomastoid_1_L", "sternocleidomastoid_2_L", "trapezius_1_L",
                 "splenius_capitis_4_R"):
        assert part in right, part
    for part in ("sternocleidomastoid_1_R", "trapezius_1_R", "splenius_capitis_4_L"):
        assert part not in right, part


def test_moment_arms_reported_beside_hyoid(result):
    ma = result["moment_arms_neutral"]["parts"]
    assert len(ma) == 94
    t = ma["trapezius_1_R"]["C7_T1"]  # a kept HYOID path: equal to OpenSim's value
    assert t["hyoid_muscle"] == "trap_cl"
    for a in ("fe", "lb", "ar"):
        assert t["model_m"][a] == pytest.approx(t["hyoid_m"][a], abs=2e-5)
    assert "analogue" in ma["multifidus_cervicis_c6_1_R"]["C7_T1"]


def test_cli_json_has_the_four_keys(tmp_path):
    import json

    from typer.testing import CliRunner

    from neckreflex.cli import app

    out = tmp_path / "s.json"
    res = CliRunner().invoke(app, ["strength", "--json", str(out)])
    assert res.exit_code == 0, res.output
    d = json.loads(out.read_text())
    for k in ("flexion_Nm", "extension_Nm", "lateral_bending_Nm", "axial_rotation_Nm"):
        assert isinstance(d[k], float), k  # the locked protocol keeps its keys
        assert isinstance(d["whole_neck"][k], float), k
    for k in ("synergy_flexion_Nm", "synergy_extension_Nm"):
        assert d["whole_neck"][k] == d[k]
    wn = d["whole_neck"]
    assert wn["force_point"] == "head_cg" and "head CG" in wn["force_point_source"]
    for ex in ("flexion", "extension", "lateral_bending_right", "axial_rotation_right"):
        shares = wn["exertions"][ex]["by_muscle"]
        assert sum(v["share"] for v in shares.values()) == pytest.approx(1.0, rel=1e-9)
    sens = wn["point_sensitivity"]
    assert sens["shift_m"] == 0.03 and set(sens) >= {"point_up", "point_down", "point_anterior", "point_posterior"}


def test_joint_centre_moment_is_moment_arm_times_force(result):
    """Flexion about the C7-T1 joint centre equals sum F_max * (-r_fe) over the agonists that
    flex there (all flexion agonists at the resolution point do)."""
    ma = result["moment_arms_neutral"]["parts"]
    ex = result["exertions"]["flexion"]
    tot = 0.0
    for part in ex["agonists"]:
        right = part[:-2] + "_R"
        tot += ma[right]["fmax_N"] * -ma[right]["C7_T1"]["model_m"]["fe"]
    assert ex["moment_about_C7_T1_joint_centre_Nm"] == pytest.approx(tot, rel=1e-9)


# ---------------------------------------------------------------- whole neck (SPEC 4.4 b)
@pytest.fixture(scope="module")
def whole():
    from neckreflex.model.plant import Plant
    from neckreflex.model.strength import whole_neck_strength

    p = Plant()
    return p, whole_neck_strength(p)


def _lp_activations(p, name, offset=(0.0, 0.0, 0.0)):
    """The LP's matrices of one exertion (part generalized forces, support, constant terms)."""
    from neckreflex.model.strength import _whole_neck_matrices

    G, ext, const, P = _whole_neck_matrices(p, offset, False)
    return G, ext[name], const, P


def test_whole_neck_equilibrium_checked_independently(whole):
    """At the reported support force, activations exist that put every joint DOF in equilibrium,
    checked with the plant's own static residual (Hill law at lambda = 1) and MuJoCo's mj_applyFT
    for the support force (neither is what the LP was built from)."""
    import mujoco
    from scipy.optimize import linprog

    from neckreflex.model.builder import WORLD_TO_J211

    p, r = whole
    for name, d in (("flexion", (-1.0, 0, 0)), ("extension", (1.0, 0, 0)), ("lateral_bending_right", (0, -1.0, 0))):
        s_max = r["exertions"][name]["support_force_N"]
        G, g_ext, const, P = _lp_activations(p, name)
        n = G.shape[1]
        # activations holding s_max (any feasible point)
        sol = linprog(np.zeros(n), A_eq=G, b_eq=-(const + g_ext * s_max), bounds=[(0, 1)] * n, method="highs")
        assert sol.status == 0
        a = sol.x
        p.reset()
        p.set_gravity([0.0, 0.0, 0.0])
        q0 = p.joint_coordinates().ravel()
        res = p.static_residual(q0, a)  # passive + muscles (+ zero gravity) at neutral
        f_world = WORLD_TO_J211 @ (np.asarray(d, float) * s_max)
        qf = np.zeros(p.model.nv)
        mujoco.mj_applyFT(p.model, p.data, f_world, np.zeros(3), WORLD_TO_J211 @ P, p.info.body_id["skull"], qf)
        assert np.max(np.abs(res + qf)) < 1e-6, name
        p.reset()


def test_whole_neck_force_is_the_largest(whole):
    """1 % more support force cannot be held: no activations 0 <= a <= 1 balance every DOF."""
    from scipy.optimize import linprog

    p, r = whole
    for name in ("flexion", "extension", "lateral_bending_right", "axial_rotation_right"):
        e = r["exertions"][name]
        s_max = e.get("support_force_N", e.get("support_moment_Nm"))
        G, g_ext, const, _ = _lp_activations(p, name)
        n = G.shape[1]
        for f, ok in ((0.99, 0), (1.01, 2)):  # 2: infeasible
            sol = linprog(np.zeros(n), A_eq=G, b_eq=-(const + g_ext * s_max * f), bounds=[(0, 1)] * n,
                          method="highs")
            assert sol.status == ok, (name, f, sol.message)


def test_whole_neck_moment_closed_form_and_symmetry(whole):
    """A horizontal support force s at P: its moment about the resolution point O is s times the
    vertical lever (flexion/extension) and the lateral one mirrors; left = right."""
    p, r = whole
    P, O = np.array(r["force_point_j211_m"]), np.array(r["resolution_point_j211_m"])
    ex = r["exertions"]
    for name in ("flexion", "extension"):
        assert ex[name]["moment_Nm"] == pytest.approx(ex[name]["support_force_N"] * (O[2] - P[2]), rel=1e-12)
    lb = ex["lateral_bending_right"]
    assert lb["moment_Nm"] == pytest.approx(lb["support_force_N"] * (O[2] - P[2]), rel=1e-12)
    for a, b in (("lateral_bending_right", "lateral_bending_left"), ("axial_rotation_right", "axial_rotation_left")):
        assert ex[a]["moment_Nm"] == pytest.approx(ex[b]["moment_Nm"], rel=1e-6)
    assert r["gravity_included"] is False
    for e in ex.values():
        assert e["equilibrium_residual_Nm"] < 1e-6


def test_whole_neck_is_below_the_locked_spine_and_moves_with_the_rule(whole):
    """Holding every joint costs strength compared with a rigid spine; the F_max rule matters
    (the reference's PCSA x 0.5 MPa gives other whole-neck numbers)."""
    from neckreflex.model.plant import Plant, PlantOptions
    from neckreflex.model.strength import whole_neck_strength

    p, r = whole
    locked = strength(p, whole_neck=False)
    for k in ("flexion_Nm", "extension_Nm", "lateral_bending_Nm", "axial_rotation_Nm"):
        assert 0 < r[k] < locked[k], k
    pc = whole_neck_strength(Plant(options=PlantOptions(fmax_source="pcsa")), with_shares=False)
    assert abs(pc["extension_Nm"] - r["extension_Nm"]) > 1.0
