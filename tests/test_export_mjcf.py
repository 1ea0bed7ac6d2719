"""``neckreflex export --format mjcf``: a standalone MJCF that stock MuJoCo loads and steps,
that attaches under another model's body, and that the controller drives (issue 9)."""

from __future__ import annotations

import time
import warnings

import mujoco
import numpy as np
import pytest
from typer.testing import CliRunner

from neckreflex.cli import app
from neckreflex.model.builder import WORLD_TO_J211
from neckreflex.model.plant import Plant
from neckreflex.mjcf.export import (
    MARKER,
    element_parts,
    isometric_strength,
    mjcf_text,
    passive_head_drop,
)


@pytest.fixture(scope="module")
def xml(tmp_path_factory):
    path = tmp_path_factory.mktemp("export") / "neck.xml"
    r = CliRunner().invoke(app, ["export", "--format", "mjcf", str(path)])
    assert r.exit_code == 0, r.output
    return path


@pytest.fixture(scope="module")
def plant():
    from neckreflex.model.plant import Plant

    return Plant()


def test_loads_and_steps_in_stock_mujoco(xml, plant):
    t0 = time.perf_counter()
    m = mujoco.MjModel.from_xml_path(str(xml))
    assert time.perf_counter() - t0 < 5.0  # explicit length ranges: nothing computed at load
    d = mujoco.MjData(m)
    assert m.nu == m.ntendon == plant.info.n_elements == 200 and m.nv == 24
    assert m.site("head_cg").id >= 0 and m.site("T1_centre").id >= 0
    # native muscles with the parts' F_max and the explicit length ranges; by default they take
    # the controller's activation as it is (no MuJoCo activation state: the package plant's path)
    assert np.all(m.actuator_dyntype == mujoco.mjtDyn.mjDYN_NONE) and m.na == 0
    assert np.all(m.actuator_gaintype == mujoco.mjtGain.mjGAIN_MUSCLE)
    np.testing.assert_allclose(m.actuator_gainprm[:, 2], plant.info.elem_fmax, rtol=1e-5)  # XML: 6 digits
    lr = m.actuator_lengthrange
    np.testing.assert_allclose(lr[:, 0] / 0.75, plant.l_ref, rtol=1e-5)
    np.testing.assert_allclose(lr[:, 1] / 1.05, plant.l_ref, rtol=1e-5)
    # joints: the plant's linear stiffness and physical damping, level-major
    np.testing.assert_allclose(m.jnt_stiffness, plant.info.k_lin)
    np.testing.assert_allclose(m.dof_damping, plant.passive.c)  # the package plant's joint damping
    # the package plant's muscle parallel damping as linear tendon damping, N s/m
    dm = plant.options.muscle_damping_effective
    np.testing.assert_allclose(m.tendon_damping, plant.info.elem_fmax * dm / (plant.hill.params.v_max * plant.l_ref), rtol=1e-5)
    d.ctrl[:] = 0.2
    for _ in range(1000):
        mujoco.mj_step(m, d)
    assert np.all(np.isfinite(d.qpos)) and np.all(np.isfinite(d.qvel))
    # ctrl is the activation itself: every muscle pulls at once (no activation state to fill)
    assert np.all(np.isfinite(d.actuator_force)) and np.all(d.actuator_force < 0)
    assert xml.read_text().splitlines()[0].find(MARKER) > 0
    # --activation mujoco: MuJoCo's muscle activation plays stage 2 (10 / 40 ms)
    mm = mujoco.MjModel.from_xml_string(mjcf_text(activation="mujoco"))
    assert np.all(mm.actuator_dyntype == mujoco.mjtDyn.mjDYN_MUSCLE) and mm.na == mm.nu
    np.testing.assert_allclose(mm.actuator_dynprm[:, :2], [[0.010, 0.040]] * mm.nu)
    dd = mujoco.MjData(mm)
    dd.ctrl[:] = 0.2
    for _ in range(1000):
        mujoco.mj_step(mm, dd)
    assert np.all(np.isfinite(dd.qpos)) and 0.05 < dd.act.min() <= dd.act.max() < 0.25  # followed ctrl = 0.2
    with pytest.raises(ValueError, match="activation 'both'"):
        mjcf_text(activation="both")


def test_refuses_to_overwrite_foreign_files(tmp_path, xml):
    runner = CliRunner()
    foreign = tmp_path / "mine.xml"
    foreign.write_text("<mujoco/>\n")
    r = runner.invoke(app, ["export", str(foreign)])
    assert r.exit_code == 2 and "refusing to overwrite" in r.output
    assert foreign.read_text() == "<mujoco/>\n"
    own = tmp_path / "own.xml"
    own.write_text(xml.read_text())
    r = runner.invoke(app, ["export", str(own)])  # a file we wrote may be replaced
    assert r.exit_code == 0, r.output
    r = runner.invoke(app, ["export", "--format", "urdf", str(tmp_path / "x.xml")])
    assert r.exit_code == 2 and "must be one of" in r.output
    r = runner.invoke(app, ["export", str(tmp_path / "x.txt")])
    assert r.exit_code == 2 and ".xml" in r.output


def test_attaches_under_a_torso_body_of_another_model(xml):
    parent = mujoco.MjSpec()
    parent.option.timestep = 5e-4
    parent.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    body = parent.worldbody.add_body(name="seat_torso", pos=[0.3, 0.0, 1.0])
    body.add_geom(type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.15, 0.2, 0.3], pos=[0, 0, -0.35])
    site = body.add_site(name="neck_mount", pos=[0.0, 0.0, 0.05])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # MuJoCo reports keeping the parent's options
        parent.attach(mujoco.MjSpec.from_file(str(xml)), prefix="neck_", site=site)
    m = parent.compile()
    d = mujoco.MjData(m)
    assert m.nu == 200 and m.body("neck_skull").parentid != 0
    mujoco.mj_forward(m, d)
    np.testing.assert_allclose(d.site("neck_T1_centre").xpos, [0.3, 0.0, 1.05], atol=1e-9)
    for _ in range(1000):
        mujoco.mj_step(m, d)
    assert np.all(np.isfinite(d.qpos))
    # gravity pulls the passive head down and forward of its start, and it stays near the seat
    h = d.site("neck_head_cg").xpos - d.site("neck_T1_centre").xpos
    assert 0.05 < np.linalg.norm(h) < 0.3
    names, idx = element_parts(m)
    assert len(names) == 188 and sorted(set(idx.tolist())) == list(range(188))


def _drive(m, mode, duration_s=0.15):
    """Head drop at 0 deg in the exported model, closed loop through ctrl = excitation."""
    from neckreflex.control import ControllerConfig, ReflexController

    d = mujoco.MjData(m)
    m.opt.gravity[:] = WORLD_TO_J211 @ np.array([9.81, 0.0, 0.0])
    _, part = element_parts(m)
    S = np.zeros((188, m.nu))
    S[part, np.arange(m.nu)] = 1.0
    dt = m.opt.timestep
    own = m.na == 0  # the default export takes the controller's activation; else MuJoCo's plays stage 2
    ctl = ReflexController(ControllerConfig(mode=mode, a_min=0.03), dt=dt, output="activation" if own else "excitation")
    mujoco.mj_forward(m, d)
    hs, ts = m.site("head_cg").id, m.site("T1_centre").id

    def hn():
        return WORLD_TO_J211 @ (d.site_xpos[hs] - d.site_xpos[ts])

    h0 = hn()
    u = ctl.reset(0.0, h0, S @ d.ten_length)
    if not own:
        d.act[:] = u[part]  # start at the tone the controller asks for
    peak = 0.0
    for k in range(1, int(round(duration_s / dt)) + 1):
        d.ctrl[:] = u[part]
        mujoco.mj_step(m, d)
        u = ctl.step(k * dt, hn(), S @ d.ten_length, S @ d.ten_velocity)
        peak = max(peak, float(hn()[0] - h0[0]))
    assert np.all(np.isfinite(d.qpos))
    return peak, (d.ctrl.copy() if own else d.act.copy())  # the activation the muscles had


@pytest.mark.parametrize("activation", ["controller", "mujoco"])
def test_controller_output_drives_the_export(xml, activation):
    """Closed loop in the export: the controller's activation (default) or its excitation
    through MuJoCo's muscle dynamics (``--activation mujoco``) holds the head."""
    m = mujoco.MjModel.from_xml_path(str(xml)) if activation == "controller" else \
        mujoco.MjModel.from_xml_string(mjcf_text(activation="mujoco"))
    p_passive, a_passive = _drive(m, "passive")
    p_kmlf, a_kmlf = _drive(m, "KMLF")
    assert a_passive.max() == 0.0
    assert a_kmlf.max() > 0.1  # recruited
    assert p_kmlf < 0.5 * p_passive  # the reflexes hold the head


def test_strength_matches_package_plant(xml, plant):
    """Issue 9's equality: the export's native muscles at act = 1 give the package's strength
    (same geometry and F_max; the XML's 6 digits)."""
    from neckreflex.model.strength import strength

    m = mujoco.MjModel.from_xml_path(str(xml))
    s = isometric_strength(m)
    ref = strength(plant)["exertions"]
    for ex in ("flexion", "extension", "lateral_bending_right", "lateral_bending_left"):
        assert s[ex] == pytest.approx(ref[ex]["moment_Nm"], rel=1e-5), ex
    assert s["lateral_bending_right"] == pytest.approx(s["lateral_bending_left"], rel=1e-6)


def test_passive_head_drop_within_5_percent_of_the_package(xml):
    """Issue 16: with the ROM as native joint limits the export's passive head drop (peak x')
    is within 5 % of the package plant's at 0 and 90 deg (docs/model.md §11; before the limits:
    +15 % / +20 %)."""
    from neckreflex.experiments.runner import run_scenario
    from neckreflex.experiments.scenario import Scenario

    m = mujoco.MjModel.from_xml_path(str(xml))
    for phi in (0.0, 90.0):
        e = passive_head_drop(m, phi)["peak_xprime_mm"]
        p = run_scenario(Scenario(mode="passive", direction_deg=phi)).metrics["peak_xprime_displacement_mm"]
        print(f"phi {phi}: export {e:.1f} mm, package {p:.1f} mm ({(e - p) / p:+.1%})")
        assert abs(e - p) <= 0.05 * p, (phi, e, p)


def test_native_curves_match_the_stated_choices(xml):
    """MuJoCo's own curve functions on the exported parameters (issue 23): a `general` actuator
    with MuJoCo's muscle gain and a muscle bias of its own; L0 = L_ref (f_L peak 1 at neutral),
    no passive force up to L_ref (bias and tendon spring), the tendon spring from L_ref on, the
    eccentric plateau the fitted fvmax (< the package's asymptote 1.5)."""
    from neckreflex.mjcf.export import muscle_fit

    m = mujoco.MjModel.from_xml_path(str(xml))
    fit = muscle_fit()
    assert np.all(m.actuator_biastype == mujoco.mjtBias.mjBIAS_MUSCLE)
    np.testing.assert_allclose(m.tendon_lengthspring[:, 0], 0.0)
    for a in (0, 57, 199):
        gp = m.actuator_gainprm[a, :9].copy()
        bp = m.actuator_biasprm[a, :9].copy()
        lr = m.actuator_lengthrange[a]
        L0 = (lr[1] - lr[0]) / 0.3
        fm = gp[2]
        assert m.tendon_lengthspring[m.actuator_trnid[a, 0], 1] == pytest.approx(L0, rel=1e-5)

        def gain(lam, v=0.0):
            return -mujoco.mju_muscleGain(lam * L0, v * 10 * L0, lr, m.actuator_acc0[a], gp) / fm

        def bias(lam):
            return -mujoco.mju_muscleBias(lam * L0, lr, m.actuator_acc0[a], bp) / fm

        assert gain(1.0) == pytest.approx(1.0, abs=1e-6)
        assert gain(0.99) < 1.0 and gain(1.01) < 1.0
        assert bias(1.0) == 0.0 and bias(fit.fp_onset - 1e-3) == 0.0 and bias(fit.fp_onset + 0.05) > 0.0
        assert gain(1.0, 5.0) == pytest.approx(fit.fvmax, rel=1e-5) and fit.fvmax < 1.5
        assert bp[2] == fm  # the bias carries the element's F_max too


def test_export_carries_the_given_plant_options(tmp_path):
    """The exported damping follows PlantOptions (e.g. a preset's), linearly."""
    from neckreflex.mjcf.export import write_mjcf
    from neckreflex.model.plant import PlantOptions

    a = write_mjcf(tmp_path / "a.xml", options=PlantOptions(muscle_damping_coefficient=0.02,
                                                           intervertebral_damping="uniform",
                                                           intervertebral_damping_Nms_per_rad=1.0))
    b = write_mjcf(tmp_path / "b.xml", options=PlantOptions(muscle_damping_coefficient=0.08,
                                                           intervertebral_damping="uniform",
                                                           intervertebral_damping_Nms_per_rad=3.0))
    ma, mb = mujoco.MjModel.from_xml_path(str(a)), mujoco.MjModel.from_xml_path(str(b))
    np.testing.assert_allclose(mb.tendon_damping, 4.0 * ma.tendon_damping, rtol=1e-4)
    np.testing.assert_allclose(ma.dof_damping, 1.0)
    np.testing.assert_allclose(mb.dof_damping, 3.0)
    c = write_mjcf(tmp_path / "c.xml")  # the default: HYOID's per-level damping, as the plant
    np.testing.assert_allclose(mujoco.MjModel.from_xml_path(str(c)).dof_damping,
                               Plant().passive.c, rtol=1e-5)
