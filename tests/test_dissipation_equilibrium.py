"""PlantOptions (SPEC §2.4 dissipation), the upright static equilibrium (§4.2) and its rule."""

import numpy as np
import pytest

from neckreflex.experiments.runner import get_plant, run_scenario, validate
from neckreflex.experiments.scenario import Scenario, read_config_toml
from neckreflex.experiments.study import upright_stability
from neckreflex.model.plant import Plant, PlantOptions


# ---------------------------------------------------------------- options
def test_plant_options_round_trip_and_validation():
    o = PlantOptions(intervertebral_damping="uniform", intervertebral_damping_Nms_per_rad=3.0,
                     muscle_damping=False, fmax_scale=0.8, fmax_source="pcsa")
    assert PlantOptions.from_dict(o.to_dict()) == o
    assert PlantOptions.from_dict({}) == PlantOptions() and PlantOptions().fmax_scale == 1.0
    d = PlantOptions()  # SPEC 2.2 / 2.4 (revised) defaults
    assert d.fmax_source == "hyoid" and d.intervertebral_damping == "hyoid"
    with pytest.raises(ValueError, match=r"unknown plant option.*'damping'"):
        PlantOptions.from_dict({"damping": 1.0})
    with pytest.raises(ValueError, match="intervertebral_damping_Nms_per_rad: -1.0 outside"):
        PlantOptions(intervertebral_damping="uniform", intervertebral_damping_Nms_per_rad=-1.0)
    with pytest.raises(ValueError, match="fmax_scale: 0.0 outside"):
        PlantOptions(fmax_scale=0.0)
    with pytest.raises(ValueError, match="muscle_damping: 'yes' must be true or false"):
        PlantOptions(muscle_damping="yes")
    with pytest.raises(ValueError, match="muscle_damping_coefficient: 'x' is not a finite number"):
        PlantOptions(muscle_damping_coefficient="x")
    with pytest.raises(ValueError, match="fmax_source: 'osim' must be one of"):
        PlantOptions(fmax_source="osim")
    # the old switch is refused with the new names (never silently reinterpreted)
    with pytest.raises(ValueError, match="no longer a switch.*'hyoid'.*what false meant.*'uniform'"):
        PlantOptions(intervertebral_damping=False)
    # a uniform value that would have no effect is refused, not ignored
    with pytest.raises(ValueError, match="has no effect with intervertebral_damping = 'hyoid'"):
        PlantOptions(intervertebral_damping_Nms_per_rad=3.0)


def test_options_reach_the_plant():
    from neckreflex.model.data import load_model_data

    hyoid = Plant(options=PlantOptions(muscle_damping=False))
    lit = Plant(options=PlantOptions(intervertebral_damping="uniform", intervertebral_damping_Nms_per_rad=2.5,
                                     muscle_damping_coefficient=0.07, fmax_scale=0.5))
    none = Plant(options=PlantOptions(intervertebral_damping="none"))
    scaled = Plant(options=PlantOptions(intervertebral_damping_scale=2.0))
    # default: HYOID's per-level bushing damping (SPEC 2.4 revised), 0.1 s x its stiffness,
    # as the data file gives it per level and axis (joints.csv, HYOID's .osim)
    c_data = np.concatenate([load_model_data().joint_of_child(b).c for b in
                             ("C7", "C6", "C5", "C4", "C3", "C2", "C1", "skull")])
    np.testing.assert_allclose(hyoid.passive.c, c_data, rtol=1e-12)
    np.testing.assert_allclose(hyoid.passive.c, 0.1 * hyoid.passive.k, rtol=1e-6)
    fe = hyoid.passive.c.reshape(-1, 3)[:, 0]  # flexion-extension, C7-T1 first
    np.testing.assert_allclose(fe, [2.75, 2.75, 2.75, 2.32, 2.32, 0.78, 0.78, 0.78], atol=0.006)
    np.testing.assert_allclose(lit.passive.c, 2.5)
    np.testing.assert_allclose(none.passive.c, 0.0)
    np.testing.assert_allclose(scaled.passive.c, 2.0 * hyoid.passive.c)
    assert hyoid.hill.params.damping == 0.0 and lit.hill.params.damping == 0.07
    np.testing.assert_allclose(lit.hill.f_max, 0.5 * hyoid.hill.f_max)


def test_damping_is_integrated_implicitly():
    """Dampers far beyond the explicit limit (c·dt/I ≫ 2 on vertebrae of ~1e-4 kg m²) stay
    stable at dt = 2 ms, and a stiffer damper slows the fall (it dissipates)."""
    peaks = []
    for c, d in ((0.0, 0.0), (50.0, 10.0)):
        p = Plant(dt=2e-3, options=PlantOptions(intervertebral_damping="uniform", intervertebral_damping_Nms_per_rad=c,
                                                muscle_damping_coefficient=d))
        p.set_gravity([9.81, 0.0, 0.0])
        h0 = p.head_cg()
        disp = []
        for _ in range(100):
            p.step()
            disp.append(np.linalg.norm(p.head_cg() - h0))
        assert np.all(np.isfinite(disp))
        peaks.append(max(disp))
    assert peaks[1] < 0.5 * peaks[0]


def test_scenario_plant_table_and_cached_plants(tmp_path):
    cfg = tmp_path / "c.toml"
    cfg.write_text("[scenario]\nmode = 'KF'\n[plant]\nintervertebral_damping = 'uniform'\n"
                   "intervertebral_damping_Nms_per_rad = 3.0\n")
    scn_over, _ = read_config_toml(cfg)
    scn = Scenario.from_dict({"name": "x", **scn_over})
    assert scn.plant == {"intervertebral_damping": "uniform", "intervertebral_damping_Nms_per_rad": 3.0}
    with pytest.raises(ValueError, match="unknown plant option"):
        validate(Scenario(plant={"nope": 1}))
    with pytest.raises(ValueError, match="'plant'"):
        Scenario(plant=[1])
    a = get_plant(5e-4, PlantOptions(intervertebral_damping="uniform", intervertebral_damping_Nms_per_rad=3.0))
    assert a is get_plant(5e-4, PlantOptions.from_dict(scn.plant))
    assert a is not get_plant(5e-4)


@pytest.mark.parametrize("phi", [0.0, 90.0])
def test_dt_halving_closed_loop_kmlf(phi):
    """KMLF head drop with the shipped dissipation: halving dt moves the peak < 0.5 mm."""
    peaks = []
    for dt in (5e-4, 2.5e-4):
        out = run_scenario(Scenario(mode="KMLF", direction_deg=phi, duration_s=0.25, dt_s=dt, record_dt_s=1e-3))
        d = np.stack([out.kinematics[f"head_d{a}_mm"] for a in "xyz"], axis=1)
        peaks.append(np.linalg.norm(d, axis=1).max())
    assert abs(peaks[0] - peaks[1]) < 0.5, peaks


# ---------------------------------------------------------------- equilibrium and the rule
def test_upright_starts_from_neutral_and_never_arms_mlf():
    """SPEC 4.2 (revised): upright starts at HYOID's neutral posture, gravity on at t = 0; the
    tone is the gravity-opposing (extensor) pattern; static gravity never arms MLF."""
    out = run_scenario(Scenario(name="u", mode="KMLF", posture="upright", duration_s=0.05))
    p = get_plant(5e-4)
    p.reset()
    np.testing.assert_array_equal(out.result.head_cg_m[0], p.head_cg())  # t = 0: neutral
    assert out.result.meta["mlf_arming_time_s"] is None  # static gravity: KMLF is KF only
    assert out.result.meta["alpha_onset_deg"] == pytest.approx(180.0)
    # gravity acts from t = 0 on: the head starts to move (neutral is not an equilibrium)
    assert np.linalg.norm(out.result.head_cg_m[-1] - out.result.head_cg_m[0]) > 1e-5
    # the static equilibrium stays a tool of the plant (never the start)
    assert hasattr(p, "static_equilibrium")


def _kin(disp_mm, rot_deg, dt=0.01):
    n = len(disp_mm)
    d = np.asarray(disp_mm, float)
    return {"time_s": np.arange(n) * dt, "head_dx_mm": d[:, 0], "head_dy_mm": d[:, 1], "head_dz_mm": d[:, 2],
            "head_rotation_deg": np.asarray(rot_deg, float)}


def test_upright_rule_checks_each_criterion():
    t = np.arange(201) * 0.01  # 2 s
    still = np.zeros((201, 3))
    assert upright_stability(_kin(still, np.zeros(201)))["stable"]
    osc = still.copy()
    osc[:, 0] = 1.1 * np.sin(2 * np.pi * 3 * t)  # ±1.1 mm: 2.2 mm range in the last 0.5 s
    r = upright_stability(_kin(osc, np.zeros(201)))
    assert not r["stable"] and r["late_range_mm"] == pytest.approx(2.2, rel=0.01)
    osc[:, 0] *= 0.8  # 1.76 mm range: settled
    assert upright_stability(_kin(osc, np.zeros(201)))["stable"]
    far = still.copy()
    far[:, 2] = 16.0 * np.minimum(t, 1.0)  # still in the end, but 16 mm from the start
    assert not upright_stability(_kin(far, np.zeros(201)))["stable"]
    assert not upright_stability(_kin(still, np.full(201, 5.1)))["stable"]  # 5 deg from neutral (SPEC 4.2)
    assert upright_stability(_kin(still, np.full(201, 4.9)))["stable"]


def test_report_findings_come_from_the_numbers():
    from types import SimpleNamespace

    from neckreflex.analysis.report import headdrop_findings, upright_findings

    up = {"stable": True, "stability": {"late_range_mm": 0.7, "end_displacement_mm": 3.9, "end_rotation_deg": 4.0,
                                        "max_displacement_mm": 4.3}}
    bad = {"stable": False, "stability": {"late_range_mm": 110.0, "end_displacement_mm": 69.5,
                                          "end_rotation_deg": 28.1, "max_displacement_mm": 73.3}}
    text = " ".join(upright_findings(up, {"calibrated": bad}))
    assert "the head settles" in text and "0.7 mm over the last 0.5 s, 3.9 mm and 4.0° from neutral" in text
    assert "<code>calibrated</code>" in text and "<b>does not settle</b>" in text and "110.0 mm" in text
    t = np.arange(401) * 1e-3
    xp = np.where(t < 0.07, 150 * t, 10.5 - 300 * (t - 0.07))  # forward 10.5 mm at 70 ms, then back
    run = {"scenario": SimpleNamespace(posture="lying", mode="KMLF", direction_deg=0.0),
           "kin": {"time_s": t, "head_dxp_mm": np.maximum(xp, -60.0)}}
    (f,) = headdrop_findings([run])
    assert "first forward peak 10.5 mm at 70 ms" in f and "rebound to -60.0 mm" in f
    calm = {"scenario": run["scenario"], "kin": {"time_s": t, "head_dxp_mm": np.abs(xp)}}
    assert headdrop_findings([calm]) == []
