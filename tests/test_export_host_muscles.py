"""``neckreflex export --muscles host``: plain force actuators on the tendons, the package's own
Hill law computed each step by ``NeckAdapter.apply`` (issue 23; docs/model.md §11.7a)."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
from typer.testing import CliRunner

from neckreflex.cli import app
from neckreflex.mjcf.adapter import NeckAdapter
from neckreflex.mjcf.export import (
    NUMERIC_HILL_LREF,
    HostMuscles,
    export_spec,
    is_host_muscle_export,
    isometric_strength,
    mjcf_text,
    passive_head_drop,
)
from neckreflex.model.hill import hill_force


@pytest.fixture(scope="module")
def host_xml(tmp_path_factory):
    path = tmp_path_factory.mktemp("export_host") / "neck.xml"
    r = CliRunner().invoke(app, ["export", "--format", "mjcf", str(path), "--preset", "calibrated",
                                 "--muscles", "host"])
    assert r.exit_code == 0, r.output
    assert "force" in r.output
    return path


def _plant(preset):
    from neckreflex.experiments.runner import get_plant, plant_options
    from neckreflex.experiments.scenario import Scenario

    return get_plant(5e-4, plant_options(Scenario(preset=preset)))


def test_host_export_is_plain_force_actuators_and_the_default_is_unchanged(host_xml):
    m = mujoco.MjModel.from_xml_path(str(host_xml))
    assert m.nu == 200 and m.na == 0
    assert np.all(m.actuator_gaintype == mujoco.mjtGain.mjGAIN_FIXED)
    assert np.all(m.actuator_gainprm[:, 0] == 1.0)
    assert np.all(m.actuator_biastype == mujoco.mjtBias.mjBIAS_AFFINE)
    assert not np.any(m.actuator_ctrllimited)
    assert np.all(m.tendon_stiffness == 0.0) and np.all(m.tendon_damping == 0.0)  # the Hill law holds them
    assert is_host_muscle_export(m)
    # the default export: MuJoCo's native muscle, no Hill numerics
    d = mujoco.MjModel.from_xml_string(mjcf_text(preset="calibrated"))
    assert np.all(d.actuator_gaintype == mujoco.mjtGain.mjGAIN_MUSCLE)
    assert not is_host_muscle_export(d)
    assert mujoco.mj_name2id(d, mujoco.mjtObj.mjOBJ_NUMERIC, NUMERIC_HILL_LREF) < 0
    with pytest.raises(ValueError, match="muscles 'host'"):
        export_spec(muscles="host", activation="mujoco")
    with pytest.raises(ValueError, match="muscles 'both'"):
        export_spec(muscles="both")
    r = CliRunner().invoke(app, ["export", "--format", "mjcf", str(host_xml.with_name("x.xml")),
                                 "--muscles", "host", "--activation", "mujoco"])
    assert r.exit_code == 2 and "--muscles" in r.output
    assert not host_xml.with_name("x.xml").exists()


def test_host_force_is_hill_py_at_any_state(host_xml):
    """MuJoCo's actuator force after ``apply`` is the package's hill_force (F_max, L_ref as the
    package plant's, parallel damping included), and the affine bias carries ∂F/∂L̇."""
    m = mujoco.MjModel.from_xml_path(str(host_xml))
    d = mujoco.MjData(m)
    neck = NeckAdapter(m, d)
    assert neck.muscles == "host" and neck.controller_output == "activation"
    hm = neck.host_muscles
    plant = _plant("calibrated")
    np.testing.assert_allclose(hm.l_ref, plant.l_ref, rtol=1e-9)  # from the neutral keyframe
    np.testing.assert_allclose(hm.bank.f_max, plant.hill.f_max, rtol=1e-5)  # the XML's 6 digits
    assert hm.bank.params == plant.hill.params
    rng = np.random.default_rng(3)
    fast = 0.0
    for _ in range(5):
        d.qpos[neck.qpos_adr] = neck.neutral_qpos() + rng.normal(0.0, 0.05, 24)
        d.qvel[neck.dof_adr] = rng.normal(0.0, 1.5, 24)
        mujoco.mj_forward(m, d)
        a = rng.uniform(0.0, 1.0, 188)
        neck.apply(a, check_rom=False)
        mujoco.mj_forward(m, d)
        L, V = d.ten_length[hm.tendon_ids], d.ten_velocity[hm.tendon_ids]
        F, b = hill_force(a[neck.actuator_part], L, V, hm.l_ref, hm.bank.f_max, hm.bank.params)
        np.testing.assert_allclose(-d.actuator_force[neck.actuator_ids], F, rtol=0, atol=1e-9 * hm.bank.f_max.max())
        np.testing.assert_allclose(m.actuator_biasprm[neck.actuator_ids, 2], -b, rtol=1e-12)
        fast = max(fast, float(np.max(np.abs(V) / (10.0 * hm.l_ref))))
    assert fast > 0.5  # the states reach far into the force-velocity curve


def test_implicit_modes_set_the_bias_slope(host_xml):
    m = mujoco.MjModel.from_xml_path(str(host_xml))
    d = mujoco.MjData(m)
    d.qpos[:] = m.key_qpos[0]
    d.qvel[:] = 0.3
    mujoco.mj_forward(m, d)
    for implicit in ("damping", "none"):
        hm = HostMuscles(m, implicit=implicit)
        F = hm.apply(d, 0.4).copy()
        mujoco.mj_forward(m, d)
        np.testing.assert_allclose(-d.actuator_force, F, rtol=0, atol=1e-9 * hm.bank.f_max.max())
        want = 0.0 if implicit == "none" else -hm.bank.f_max * hm.bank.params.damping / (10.0 * hm.l_ref)
        np.testing.assert_allclose(m.actuator_biasprm[:, 2], want, rtol=1e-12)
    with pytest.raises(ValueError, match="implicit"):
        HostMuscles(m, implicit="full")


def test_host_keyframe_strength_and_passive_drop(host_xml):
    """The keyframe's ctrl is the tone's force (−a·F_max at L_ref, at rest); strength at a = 1 is
    the package's; the passive head drops are the package plant's within 1 %."""
    from neckreflex.experiments.runner import run_scenario
    from neckreflex.experiments.scenario import Scenario
    from neckreflex.model.strength import strength

    m = mujoco.MjModel.from_xml_path(str(host_xml))
    d = mujoco.MjData(m)
    neck = NeckAdapter(m, d)
    ctl = neck.start("calibrated", mode="KMLF")
    tone_force = d.ctrl[neck.actuator_ids].copy()
    np.testing.assert_allclose(tone_force, m.key_ctrl[0, neck.actuator_ids], rtol=1e-5)
    assert np.all(tone_force < 0)
    del ctl
    s = isometric_strength(m)
    ref = strength(_plant("calibrated"))["exertions"]
    for ex in ("flexion", "extension", "lateral_bending_right", "lateral_bending_left"):
        assert s[ex] == pytest.approx(ref[ex]["moment_Nm"], rel=1e-5), ex
    for phi in (0.0, 90.0):
        e = passive_head_drop(m, phi)["peak_xprime_mm"]
        p = run_scenario(Scenario(mode="passive", direction_deg=phi, preset="calibrated")).metrics[
            "peak_xprime_displacement_mm"]
        assert abs(e - p) <= 0.01 * p, (phi, e, p)


def test_host_closed_loop_head_drop_is_the_package_plants():
    """The must-show case the native export missed (docs/model.md §11.7): `reference` KF 0°,
    lying, 1 g, 0.4 s — with host muscles the peak is within 2 % and 2 ms of the package plant's."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tools"))
    try:
        import export_vs_package as evp
    finally:
        sys.path.pop(0)
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        xml = evp._export(Path(tmp), "reference", muscles="host")
        e = evp.export_headdrop(xml, "reference", "KF", 0.0)
    p = evp.package_headdrop("reference", "KF", 0.0)
    assert abs(e["peak_mm"] - p["peak_mm"]) <= 0.02 * p["peak_mm"], (e, p)
    assert abs(e["peak_ms"] - p["peak_ms"]) <= 2.0, (e, p)


def test_host_export_holds_the_reference_set_upright():
    """Upright from the keyframe, `reference`, KMLF, 2 s (SPEC §4.2 rule): holds, as the package."""
    from test_export_muscle_fit import _upright_export  # the same protocol as the native export's test

    r = _upright_export("reference", muscles="host")
    assert r["stable"], r
    assert r["late_range_mm"] < 1.0, r  # the package plant: 0.70 mm (native export: 1.11 mm)
