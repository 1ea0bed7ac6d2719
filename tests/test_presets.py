"""Named parameter sets: reference = the paper's printed values; --preset on the commands;
every summary.json records the preset."""

from __future__ import annotations

import json

import pytest
from typer.testing import CliRunner

from neckreflex import presets
from neckreflex.cli import app
from neckreflex.control import ControllerConfig
from neckreflex.experiments.runner import make_controller_config
from neckreflex.experiments.scenario import Scenario

runner = CliRunner()


def test_reference_preset_is_the_papers_printed_values_in_si():
    c = presets.load("reference")["controller"]
    # SPEC §3 (Ólafsdóttir, Östh & Brolin 2019), printed mm–ms values converted to SI
    assert c["k_theta"] == 1.3
    assert c["k_thetadot_s"] == pytest.approx(470e-3)  # 470 ms/rad
    assert c["k_L_per_m"] == pytest.approx(0.5e3)  # 0.5 /mm
    assert c["k_Ldot_s_per_m"] == pytest.approx(0.05e-3 / 1e-3)  # 0.05 ms/mm
    assert (c["delay_K_s"], c["delay_ML_s"]) == (0.020, 0.010)
    assert (c["T_ne_s"], c["T_na_act_s"], c["T_na_deact_s"]) == (0.035, 0.010, 0.040)
    assert c["tuning_normaliser"] == 0.886
    # and the controller defaults agree with it, so runs without a preset are reference runs
    d = ControllerConfig().to_dict()
    assert all(d[k] == pytest.approx(v) for k, v in c.items())


def test_a_preset_supplies_defaults_and_the_scenario_wins():
    scn = Scenario(controller={"k_theta": 0.9})
    cfg = make_controller_config(scn)
    assert cfg.k_theta == 0.9 and cfg.k_L_per_m == 500.0
    merged = presets.apply_preset({"controller": {"k_L_per_m": 1.0}}, {"controller": {"k_L_per_m": 2.0, "k_theta": 3.0}, "plant": {}})
    assert merged["controller"] == {"k_L_per_m": 1.0, "k_theta": 3.0}


@pytest.mark.parametrize("text, msg", [
    ("[controller]\nk_theta = -1.0\n", "k_theta"),
    ("[controller]\na_min = 0.05\n", "belongs to the scenario"),
    ("[colour]\n", "unknown table"),
    ("[plant]\nnope = 1.0\n", "plant.nope: this plant has no option 'nope'"),
])
def test_bad_preset_files_fail_in_one_line(text, msg):
    with pytest.raises(ValueError, match=msg):
        presets.parse(text, "x")


def test_unknown_preset_name():
    with pytest.raises(ValueError, match="unknown preset 'best'"):
        presets.load("best")
    with pytest.raises(ValueError, match="preset"):
        Scenario(preset="best")


def test_simulate_records_the_preset_and_calibrated_differs_when_installed(tmp_path):
    out = tmp_path / "ref"
    r = runner.invoke(app, ["simulate", "--preset", "reference", "--direction", "0", "--duration", "0.05",
                            "--out", str(out), "--no-plots"])
    assert r.exit_code == 0, r.output
    s = json.loads((out / "summary.json").read_text())
    assert s["preset"] == "reference" and s["scenario"]["preset"] == "reference"
    if not presets.preset_path("calibrated").is_file():
        pytest.skip("no calibrated preset installed")
    out2 = tmp_path / "cal"
    r = runner.invoke(app, ["simulate", "--preset", "calibrated", "--direction", "0", "--duration", "0.05",
                            "--out", str(out2), "--no-plots"])
    assert r.exit_code == 0, r.output
    s2 = json.loads((out2 / "summary.json").read_text())
    assert s2["preset"] == "calibrated"
    cal = presets.load("calibrated")["controller"]
    assert all(s2["controller"][k] == pytest.approx(v) for k, v in cal.items())


def test_calibrated_preset_file_carries_its_provenance():
    if not presets.preset_path("calibrated").is_file():
        pytest.skip("no calibrated preset installed")
    p = presets.load("calibrated")["provenance"]
    for k in ("code_version", "data_file", "data_sha256", "objective", "final_objective", "seed", "evaluations",
              "parameters"):
        assert k in p, k
    from neckreflex.studies import volunteers

    assert p["data_sha256"] == volunteers.load()["sha256"]  # fitted to the shipped training file
    for v in p["parameters"].values():
        assert v["lower"] <= v["fitted"] <= v["upper"] and v["source"]


def test_bad_preset_on_the_cli_is_exit_2(tmp_path):
    r = runner.invoke(app, ["simulate", "--preset", "best", "--out", str(tmp_path / "x")])
    assert r.exit_code == 2 and "preset" in r.output


def test_installed_calibrated_preset_reproduces_its_record_and_meets_the_protocol():
    """The installed `calibrated` preset (calibration v3): a fresh simulation of the training
    protocol gives the agreement its provenance records (the record is not stale), every measure
    is within 1 SD of the training cohort, no drop rebounds against the load by more than 1 SD of
    the volunteers' drop, and the upright constraint run settles by the SPEC 4.2 rule."""
    import math

    import pytest

    from neckreflex.studies import volunteers
    from neckreflex.studies.calibration import constraint_record, Constraints
    from neckreflex.studies.core import evaluate, resolve

    if not presets.preset_path("calibrated").is_file():
        pytest.skip("no calibrated preset installed")
    prov = presets.load("calibrated")["provenance"]
    data = volunteers.load()
    assert prov["data_sha256"] == data["sha256"]
    scns = volunteers.protocol_scenarios(data)
    scns["upright_pulse"] = volunteers.upright_constraint_scenario()
    rows = {c: evaluate({"run_id": c, "base": c, "params": {}, "scenario": resolve(s, {}, "calibrated")})
            for c, s in scns.items()}
    assert all(r["status"] == "ok" for r in rows.values()), rows
    agree = volunteers.agreement(rows, data)
    for m, a in agree.items():
        rec = prov["agreement"][m.replace(".", "__")]
        assert a["sim"] == pytest.approx(rec["sim"], rel=1e-6), m
        assert abs(a["z"]) <= 1.0, (m, a["z"])
    cons = constraint_record(rows, data, Constraints(upright_pulse=True, rebound_sd=1.0))
    assert cons["penalty"] == 0.0 and cons["upright.settled"] is True, cons
    assert math.isclose(cons["upright.late_range_mm"], prov["constraints_at_best"]["upright__late_range_mm"], rel_tol=1e-6)
