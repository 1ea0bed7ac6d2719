"""The reproduction study takes a [plant] table (PlantOptions) like a [controller] table."""

from __future__ import annotations

import subprocess
import sys

import pytest

from neckreflex.experiments.study import StudyPlan
from neckreflex.model.plant import Plant, PlantOptions
from neckreflex.model.strength import strength


def test_plan_plant_options_reach_every_scenario():
    plan = StudyPlan.quick()
    plan = StudyPlan(headdrop_duration_s=plan.headdrop_duration_s, upright_duration_s=plan.upright_duration_s,
                     plant=(("muscle_damping_coefficient", 0.01),))
    scns = plan.scenarios()
    assert scns and all(s.plant == {"muscle_damping_coefficient": 0.01} for s in scns)


def test_strength_is_linear_in_the_fmax_scale():
    """At neutral with the spine locked the moment is Σ r·F_max·a: exactly linear in F_max."""
    base = strength(Plant())
    double = strength(Plant(options=PlantOptions(fmax_scale=2.0)))
    for key in ("flexion_Nm", "extension_Nm", "lateral_bending_Nm", "axial_rotation_Nm"):
        assert double[key] == pytest.approx(2.0 * base[key], rel=1e-12)


@pytest.mark.parametrize("table, words", [
    ("[plant]\nmuscle_damping_coefficient = -1.0\n", "muscle_damping_coefficient"),
    ("[scenario]\nmode = 'KF'\n", "[controller] and [plant]"),
])
def test_reproduce_config_plant_table_is_validated_first(tmp_path, table, words):
    cfg = tmp_path / "c.toml"
    cfg.write_text(table)
    r = subprocess.run([sys.executable, "-m", "neckreflex", "reproduce", "--quick", "--config", str(cfg),
                        "--out", str(tmp_path / "o")], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert words in r.stderr and not (tmp_path / "o").exists()


def test_a_min_is_set_once():
    """A [controller] a_min may not contradict the scenario's a_min; the CLI's --a-min wins."""
    from neckreflex.experiments.runner import make_controller_config
    from neckreflex.experiments.scenario import Scenario

    assert make_controller_config(Scenario(posture="upright", controller={"a_min": 0.02})).a_min == 0.02
    assert make_controller_config(Scenario(posture="upright")).a_min == 0.05
    with pytest.raises(ValueError, match="contradicts scenario a_min"):
        make_controller_config(Scenario(posture="upright", a_min=0.05, controller={"a_min": 0.03}))


def test_reproduce_refuses_a_posture_free_a_min(tmp_path):
    cfg = tmp_path / "c.toml"
    cfg.write_text("[controller]\na_min = 0.03\n")
    r = subprocess.run([sys.executable, "-m", "neckreflex", "reproduce", "--quick", "--config", str(cfg),
                        "--out", str(tmp_path / "o")], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "by posture" in r.stderr and not (tmp_path / "o").exists()


def test_an_upright_run_may_have_a_head_support_phase():
    """Every run starts from neutral (SPEC 4.2 revised), so a support phase before an upright run
    holds the head where it already is: allowed."""
    from neckreflex.experiments.runner import validate
    from neckreflex.experiments.scenario import Scenario

    validate(Scenario(posture="upright"))
    validate(Scenario(posture="upright", support_s=0.1))
    validate(Scenario(posture="lying", support_s=0.1))


def test_synergy_check_uses_the_given_tuning_table():
    """a = w(α): with a normaliser so large that every weight is ~0, the synergy moments vanish."""
    from neckreflex.control.tuning import TuningTable

    plant = Plant()
    base = strength(plant)
    tiny = strength(plant, TuningTable.load(None, normaliser=1e9))
    assert base["synergy_extension_Nm"] > 1.0
    assert abs(tiny["synergy_extension_Nm"]) < 1e-6 * base["synergy_extension_Nm"]
    assert abs(tiny["synergy_flexion_Nm"]) < 1e-6 * abs(base["synergy_flexion_Nm"])
