"""Plant: build, conventions, stability, symmetry (fast; the real packaged model)."""

import numpy as np
import pytest

from neckreflex.control.parts import default_parts
from neckreflex.model.plant import Plant, PlantDivergedError

G = 9.81


@pytest.fixture(scope="module")
def plant():
    return Plant()


def drop(dt, phi_deg, t_end=0.4, activation=0.0):
    p = Plant(dt=dt)
    p.reset()
    p.set_activations(np.full(188, activation))
    ph = np.radians(phi_deg)
    p.set_gravity(G * np.array([np.cos(ph), np.sin(ph), 0.0]))
    h0 = p.head_cg()
    disp = []
    for _ in range(int(round(t_end / dt))):
        p.step()
        disp.append(p.head_cg() - h0)
    return np.array(disp), p


def test_188_parts_actuated(plant):
    info = plant.info
    assert info.n_parts == 188
    assert plant.parts.names == default_parts().names
    assert sorted(set(info.elem_part.tolist())) == list(range(188))
    assert plant.model.nu == info.n_elements == plant.model.ntendon
    # two series elements for the hyoid parts, one otherwise
    counts = np.bincount(info.elem_part, minlength=188)
    sth = plant.parts.group_index % 8 == 1
    hyoid = np.array([m in ("sternohyoid", "sternothyroid", "omohyoid")
                      for m in plant.parts.muscle_of_part])
    per = {e.muscle: e.elements_per_side // e.parts_per_side for e in plant.parts.muscles}
    expected = np.array([per[m] for m in plant.parts.muscle_of_part])
    np.testing.assert_array_equal(counts, expected)  # series elements as in the muscle table
    assert np.all(counts[hyoid] >= 2) and np.all(counts[~hyoid] == 1)
    assert sth[hyoid].all()


def test_fmax_rules_reach_the_plant(plant):
    """Default F_max: the data's (HYOID's forces, SPEC 2.2); fmax_source = "pcsa": the reference
    study's PCSA share x 0.5 MPa; series elements carry their part's F_max; fmax_scale on top."""
    from neckreflex.model.data import load_model_data
    from neckreflex.model.plant import PlantOptions

    md = load_model_data()
    part = plant.info.elem_part
    np.testing.assert_allclose(plant.elem_fmax, np.array([p.fmax_N for p in md.parts])[part], rtol=1e-12)
    np.testing.assert_array_equal(plant.hill.f_max, plant.elem_fmax)
    pc = Plant(options=PlantOptions(fmax_source="pcsa", fmax_scale=0.5))
    np.testing.assert_allclose(pc.elem_fmax, 0.5 * plant.parts.pcsa_m2[part] * 0.5e6, rtol=1e-6)
    assert pc.fingerprint() != plant.fingerprint()


def test_neutral_conventions(plant):
    plant.reset()
    hnv = plant.head_neck_vector()
    assert hnv[2] < -0.1  # head above T1: J211 z inferior
    assert hnv[0] > 0  # head CG anterior of T1 centre
    assert abs(hnv[1]) < 1e-9
    np.testing.assert_allclose(plant.head_cg(), hnv, atol=1e-12)  # origin at T1 centre
    for name in plant.body_names:
        np.testing.assert_allclose(plant.body_rotation(name), np.eye(3), atol=1e-12)
    np.testing.assert_allclose(plant.part_lengths(), plant._S_sum @ plant.l_ref, rtol=1e-12)
    assert plant.time == 0.0


def test_mirror_symmetry_of_sites(plant):
    plant.reset()
    m, d = plant.model, plant.data
    names = [m.site(i).name for i in range(m.nsite)]
    pos = {n: d.site_xpos[i] for i, n in enumerate(names)}
    checked = 0
    for n in names:
        if "_L#" in n or "_L@" in n:
            r = n.replace("_L#", "_R#").replace("_L@", "_R@")
            mirrored = pos[n] * np.array([1.0, -1.0, 1.0])  # world y is left-right
            assert np.linalg.norm(mirrored - pos[r]) < 1e-3, n
            checked += 1
    assert checked > 200


def test_tension_shortens_and_flexors_flex():
    p = Plant()
    parts = p.parts
    a = np.zeros(188)
    for side in "LR":
        a[parts.parts_of_muscle("sternocleidomastoid", side)] = 1.0
        a[parts.parts_of_muscle("longus_capitis", side)] = 1.0
        a[parts.parts_of_muscle("longus_colli_vertical", side)] = 1.0
    p.set_activations(a)
    L0 = p.part_lengths()
    for _ in range(100):
        p.step()
    assert np.all(p.muscle_forces()[a > 0] > 0)
    assert np.mean(p.part_lengths()[a > 0] - L0[a > 0]) < 0
    ang = p.joint_angles()
    total_flexion = sum(v["flexion"] for v in ang.values())
    assert total_flexion > 0  # anatomical flexion positive


@pytest.mark.parametrize("phi", [0.0, 90.0])
def test_passive_head_drop_finite_and_directional(phi):
    disp, p = drop(5e-4, phi)
    assert np.all(np.isfinite(disp))
    final = disp[-1]
    ph = np.radians(phi)
    along = final[0] * np.cos(ph) + final[1] * np.sin(ph)
    assert along > 0.01  # the head goes where the load pulls it
    assert np.linalg.norm(final) < 0.3


def test_dt_halving_changes_peak_below_half_mm():
    for phi in (0.0, 90.0):
        d1, _ = drop(5e-4, phi)
        d2, _ = drop(2.5e-4, phi)
        peak1 = np.linalg.norm(d1, axis=1).max()
        peak2 = np.linalg.norm(d2, axis=1).max()
        assert abs(peak1 - peak2) < 5e-4, (phi, peak1, peak2)


def test_dt_halving_active_muscles():
    d1, _ = drop(5e-4, 0.0, t_end=0.2, activation=0.2)
    d2, _ = drop(2.5e-4, 0.0, t_end=0.2, activation=0.2)
    p1 = np.linalg.norm(d1, axis=1).max()
    p2 = np.linalg.norm(d2, axis=1).max()
    assert abs(p1 - p2) < 5e-4, (p1, p2)


def test_left_right_drop_mirror():
    dl, _ = drop(5e-4, -90.0, t_end=0.2)
    dr, _ = drop(5e-4, 90.0, t_end=0.2)
    np.testing.assert_allclose(dl * np.array([1, -1, 1]), dr, atol=1e-6)


def test_passive_joint_moments_restore(plant):
    plant.reset()
    for i in range(plant.model.nv):
        q = np.zeros(plant.model.nv)
        for s in (+1, -1):
            q[i] = s * 0.5 * max(plant.info.rom_pos[i], plant.info.rom_neg[i])
            m, _ = plant.passive.elastic(q)
            assert np.sign(m[i]) == -s
            q[i] = s * 1.1 * (plant.info.rom_pos[i] if s > 0 else plant.info.rom_neg[i])
            m2, _ = plant.passive.elastic(q)
            assert abs(m2[i]) > 2.0 * plant.info.k_lin[i] * abs(q[i]) / 1.1 * 0.99
        q[i] = 0.0


def test_head_support_holds():
    p = Plant()
    p.set_head_support(True)
    p.set_gravity([0.0, 0.0, G])
    h0 = p.head_cg()
    for _ in range(400):
        p.step()
    assert np.linalg.norm(p.head_cg() - h0) < 2e-3
    p.set_head_support(False)
    for _ in range(200):
        p.step()
    assert np.linalg.norm(p.head_cg() - h0) > 2e-3


def test_reset_restores_neutral():
    disp, p = drop(5e-4, 45.0, t_end=0.05)
    p.reset()
    assert p.time == 0.0
    np.testing.assert_allclose(p.body_rotation("skull"), np.eye(3), atol=1e-12)


def test_divergence_detected():
    p = Plant()
    p.data.qvel[3] = np.nan
    p._dirty = True
    with pytest.raises(PlantDivergedError, match="t ="):
        p.step()


def test_fast_integrator_equals_mujoco_implicitfast():
    runs = {}
    for integ in ("implicitfast", "fast"):
        p = Plant(integrator=integ)
        p.set_gravity([6.9, 6.9, 0.0])
        p.set_activations(np.linspace(0.0, 0.5, 188))
        for _ in range(300):
            p.step()
        p.set_head_support(True)
        for _ in range(100):
            p.step()
        runs[integ] = (p.data.qpos.copy(), p.muscle_forces())
    np.testing.assert_allclose(runs["fast"][0], runs["implicitfast"][0], atol=1e-10)
    np.testing.assert_allclose(runs["fast"][1], runs["implicitfast"][1], rtol=1e-7, atol=1e-7)


def test_synthetic_spec_builds_and_steps():
    from neckreflex.model.builder import synthetic_plant_spec

    p = Plant(spec=synthetic_plant_spec())
    assert p.info.n_parts == 188 and p.model.nv == 24
    p.set_gravity([0.0, 9.81, 0.0])
    for _ in range(200):
        p.step()
    assert p.head_cg()[1] > 0.005  # pulled to the right


def test_cli_model_commands(tmp_path):
    import json

    from typer.testing import CliRunner

    from neckreflex.cli import app

    runner = CliRunner()
    r = runner.invoke(app, ["model", "info"])
    assert r.exit_code == 0, r.output
    assert "sternocleidomastoid" in r.output
    out = tmp_path / "s.json"
    r = runner.invoke(app, ["strength", "--json", str(out)])
    assert r.exit_code == 0, r.output
    assert json.loads(out.read_text())["flexion_Nm"] > 0


def test_body_frames_equals_per_body_calls():
    p = Plant()
    p.reset()
    p.set_gravity([5.0, 5.0, 2.0])
    for _ in range(300):
        p.step()
    names = ("skull", "C1", "C2", "C4", "C7", "torso")
    R, pos = p.body_frames(names)
    for i, n in enumerate(names):
        np.testing.assert_allclose(R[i], p.body_rotation(n), atol=1e-14)
        np.testing.assert_allclose(pos[i], p.body_position(n), atol=1e-14)
    assert not np.allclose(R[0], np.eye(3))  # the head really moved


@pytest.mark.parametrize("bad", [1.2, -0.1, float("nan")])
def test_activation_outside_bounds_is_an_error_not_a_clip(bad):
    p = Plant()
    a = np.full(188, 0.1)
    a[97] = bad
    with pytest.raises(ValueError, match=r"index 97.*must be in \[0, 1\]"):
        p.set_activations(a)


def _drop_run(plant, cache, k_L=500.0):
    from neckreflex.control import ControllerConfig, ReflexController
    from neckreflex.sim.loading import TransverseGravity
    from neckreflex.sim.loop import simulate

    ctl = ReflexController(ControllerConfig(mode="KMLF", a_min=0.03, k_L_per_m=k_L), dt=plant.dt)
    return simulate(plant, ctl, TransverseGravity(30.0), 0.03, support_s=0.02, support_cache=cache)


def test_support_cache_restores_the_phase_bit_for_bit():
    fresh = _drop_run(Plant(), None)  # never cached
    p = Plant()
    cache = {}
    first = _drop_run(p, cache, k_L=250.0)  # another controller: the support phase is the same
    assert len(cache) == 1
    hit = _drop_run(p, cache)  # restored from the cache
    assert len(cache) == 1
    for name in ("head_cg_m", "activations", "theta_rad", "qpos"):
        np.testing.assert_array_equal(getattr(hit, name), getattr(fresh, name), err_msg=name)
    assert not np.array_equal(first.activations, hit.activations)  # the runs did differ after onset


def test_support_cache_misses_when_the_model_changed():
    p = Plant()
    cache = {}
    _drop_run(p, cache)
    p.model.body_mass[p.info.body_id["skull"]] *= 1.1  # a heavier head: a new support phase
    heavier = _drop_run(p, cache)
    assert len(cache) == 2
    q = Plant()
    q.model.body_mass[q.info.body_id["skull"]] *= 1.1
    np.testing.assert_array_equal(heavier.head_cg_m, _drop_run(q, None).head_cg_m)
    p.model.eq_solref[p.info.support_eq_id] = [0.05, 1.0]  # a softer head support: missed too
    _drop_run(p, cache)
    assert len(cache) == 3
    with pytest.raises(ValueError, match="changed model"):
        Plant().restore(list(cache.values())[1])  # the heavier head's state on a standard plant


def test_part_sums_equal_the_aggregation_matrix(plant):
    plant.reset()
    plant.set_gravity([9.81, 0.0, 0.0])
    for _ in range(40):
        plant.step()
    np.testing.assert_allclose(plant.part_lengths(), plant._S_sum @ plant.data.ten_length, rtol=0, atol=1e-15)
    np.testing.assert_allclose(plant.part_velocities(), plant._S_sum @ plant.data.ten_velocity, rtol=0, atol=1e-15)
    n_series = np.bincount(plant.info.elem_part)
    assert n_series.max() > 1 and plant._el_more  # the series (hyoid) parts are covered


def test_mujoco_warnings_leave_no_log_file_in_the_working_directory(tmp_path):
    # MuJoCo's default handler appends warnings to ./MUJOCO_LOG.TXT; a Plant routes them to
    # Python warnings instead (also in fresh worker processes, which do not inherit handlers)
    import subprocess
    import sys

    code = ("import warnings, numpy as np\n"
            "from neckreflex.model.plant import Plant, PlantDivergedError\n"
            "p = Plant(); p.data.qvel[3] = np.nan; p._dirty = True\n"
            "with warnings.catch_warnings(record=True) as w:\n"
            "    warnings.simplefilter('always')\n"
            "    try:\n"
            "        p.step()\n"
            "    except PlantDivergedError:\n"
            "        pass\n"
            "print('MUJOCO-WARNINGS', sum('MuJoCo:' in str(x.message) for x in w))\n")
    r = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert "MUJOCO-WARNINGS 0" not in r.stdout and "MUJOCO-WARNINGS" in r.stdout
    assert list(tmp_path.iterdir()) == []


def test_support_cache_with_the_implicitfast_integrator():
    # implicitfast rewrites actuator_biasprm every step: the fingerprint must not see it
    p = Plant(integrator="implicitfast")
    cache = {}
    runs = [_drop_run(p, cache) for _ in range(3)]
    assert len(cache) == 1 and runs[2].meta["support_restored"]
    np.testing.assert_array_equal(runs[2].head_cg_m, runs[0].head_cg_m)


def test_support_cache_for_an_upright_run_with_a_support_phase():
    # upright runs start from neutral too (SPEC 4.2 revised): their support phase is cached
    from neckreflex.control import ControllerConfig, ReflexController
    from neckreflex.sim.loading import UprightGravity
    from neckreflex.sim.loop import simulate

    p = Plant()
    cache = {}
    ctl = ReflexController(ControllerConfig(mode="KF", a_min=0.05), dt=p.dt)
    runs = [simulate(p, ctl, UprightGravity(), 0.005, support_s=0.005, support_cache=cache) for _ in range(2)]
    assert len(cache) == 1 and runs[1].meta["support_restored"]
    np.testing.assert_array_equal(runs[1].head_cg_m, runs[0].head_cg_m)
