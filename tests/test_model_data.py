"""The packaged HYOID-derived model data (neckreflex/model/data) and its regeneration.

Everything except the regeneration/reader tests reads only the packaged files (through
``load_model_data`` / importlib.resources). The tests that need the HYOID source skip when
``../shared/data`` (next to the repository) is absent.
"""

from __future__ import annotations

import importlib.util
import sys
from importlib import resources
from pathlib import Path

import numpy as np
import pytest

from neckreflex.control.parts import default_parts
from neckreflex.model.data import load_model_data, read_table

REPO = Path(__file__).resolve().parents[1]
SHARED = (REPO / ".." / "shared" / "data").resolve()
HAVE_SHARED = (SHARED / "hyoid" / "HYOID_1.2_ScaledStrenght_UpdatedInertia.osim").exists()
FIX = Path(__file__).parent / "fixtures" / "hyoid_opensim_poses.npz"
FILES = ("bodies.csv", "joints.csv", "sites.csv", "meshes.csv", "muscle_parts.csv",
         "muscle_paths.csv", "meshes.npz", "README.md", "LICENSE-HYOID.txt")
BODIES = ("torso", "C7", "C6", "C5", "C4", "C3", "C2", "C1", "skull")
HYOID_MUSCLES = ("sternohyoid", "sternothyroid", "omohyoid")
HYOID_BODY = {"torso": "spine", "C7": "cerv7", "C6": "cerv6", "C5": "cerv5", "C4": "cerv4",
              "C3": "cerv3", "C2": "cerv2", "C1": "cerv1", "skull": "skull"}


@pytest.fixture(scope="module")
def md():
    return load_model_data()


def test_packaged_files_present():
    d = resources.files("neckreflex.model").joinpath("data")
    for f in FILES:
        assert d.joinpath(f).is_file(), f
    lic = d.joinpath("LICENSE-HYOID.txt").read_text()
    assert "MIT" in lic and "Mortensen" in lic and "e0199912" in lic and "Vasavada" in lic


def test_csv_comment_lines_only_before_header():
    d = resources.files("neckreflex.model").joinpath("data")
    for f in FILES:
        if not f.endswith(".csv"):
            continue
        lines = d.joinpath(f).read_text().splitlines()
        n = 0
        while lines[n].startswith("#"):
            n += 1
        assert n >= 1, f"{f}: no frame/unit comment"
        assert not any(ln.startswith("#") for ln in lines[n:]), f
        assert len(read_table("\n".join(lines))) == len(lines) - n - 1


def test_bodies(md):
    assert md.body_names == BODIES
    for name, b in md.bodies.items():
        assert b.parent == ("world" if name == "torso" else md.joint_of_child(name).parent)
        assert b.mass > 0
        w = np.linalg.eigvalsh(b.inertia)
        assert np.all(w > 0), name
        assert np.allclose(b.inertia, b.inertia.T)
        a, bb, c = w
        assert a + bb >= c * (1 - 1e-12) and a + c >= bb and bb + c >= a, name
        assert b.meshes, name


def test_head_and_vertebra_inertias(md):
    sk = md.bodies["skull"]
    assert sk.mass == pytest.approx(4.42)
    # Yoganandan 2009 in OpenSim axes: X anterior 0.0215, Y superior 0.0155, Z lateral 0.0233
    np.testing.assert_allclose(np.diag(sk.inertia), [0.0215, 0.0155, 0.0233])
    assert "jaw.vtp" in sk.meshes
    for v in ("C1", "C2", "C3", "C4", "C5", "C6", "C7"):
        b = md.bodies[v]
        assert 0.3 < b.mass < 0.7
        # HYOID's 0.02/0.08/0.02 placeholders must be gone: realistic values are ~1e-4
        assert np.all(np.diag(b.inertia) < 2e-3) and np.all(np.diag(b.inertia) > 1e-5), v


def test_joints(md):
    names = ("C7_T1", "C6_C7", "C5_C6", "C4_C5", "C3_C4", "C2_C3", "C1_C2", "C0_C1")
    assert tuple(md.joints) == names
    chain = BODIES
    for i, j in enumerate(md.joints.values()):
        assert (j.parent, j.child) == (chain[i], chain[i + 1])
        assert j.axis_order == "ZXY"
        np.testing.assert_array_equal(j.axes, [[0, 0, 1], [1, 0, 0], [0, 1, 0]])
        assert np.all(j.k > 0) and np.all(j.c > 0)
        assert np.all(j.rom_neg < 0) and np.all(j.rom_pos > 0)
        assert np.all(np.abs(j.q0) < 1e-5)
        assert np.all(j.parent_euler == 0) and np.all(j.child_euler == 0)
        assert np.all(j.parent_pos[2] == 0) and np.all(j.child_pos[2] == 0)
    # HYOID bushing values
    np.testing.assert_allclose(md.joints["C7_T1"].k, [27.5, 27.5, 13.75])
    np.testing.assert_allclose(md.joints["C0_C1"].k, [7.8, 7.8, 3.9])
    # C1-C2 is the axial-rotation joint
    ar = [j.rom_pos[2] for j in md.joints.values()]
    assert max(ar) == md.joints["C1_C2"].rom_pos[2]


def test_sites(md):
    need = ["head_cg", "T1_centre", "C7_spinous", "sternal_notch", "hyoid"] + [
        f"C{i}_centre" for i in range(1, 8)]
    for s in need:
        assert s in md.sites, s
        assert md.sites[s].body in BODIES
    assert md.sites["head_cg"].body == "skull"
    assert md.sites["hyoid"].body == "C4"
    assert md.sites["T1_centre"].body == "torso"
    o = md.body_origin_neutral()
    w = {k: o[s.body] + s.pos for k, s in md.sites.items()}
    # anatomical plausibility at neutral (OpenSim frame: X anterior, Y up)
    assert w["head_cg"][1] > w["C1_centre"][1] > w["C4_centre"][1] > w["C7_centre"][1]
    assert w["C7_centre"][1] > w["T1_centre"][1]
    assert w["sternal_notch"][0] > w["T1_centre"][0] > w["C7_spinous"][0]
    assert w["hyoid"][0] > w["C4_centre"][0] + 0.03
    assert 0.12 < np.linalg.norm(w["head_cg"] - w["T1_centre"]) < 0.22


def test_part_names_and_counts(md):
    pt = default_parts()
    assert md.part_names == pt.names
    assert len(md.parts) == 188
    for e in pt.muscles:
        for s in ("L", "R"):
            got = [p for p in md.parts if p.muscle == e.muscle and p.side == s]
            assert len(got) == e.parts_per_side, (e.muscle, s)
            assert [p.k for p in got] == list(range(1, e.parts_per_side + 1))
            n_el = sum(p.n_elements for p in got)
            assert n_el == e.elements_per_side, (e.muscle, n_el)


def test_fmax_pcsa_option_is_pcsa_share_times_half_mpa(md):
    """The reference study's rule (plant option fmax_source = 'pcsa'): PCSA share x 0.5 MPa."""
    pt = default_parts()
    for j, p in enumerate(md.parts):
        assert p.pcsa_m2 == pytest.approx(pt.pcsa_m2[j], rel=1e-6)
        assert p.fmax_pcsa_N == pytest.approx(p.pcsa_m2 * 0.5e6, rel=1e-6)


#: the copy of HYOID shipped with the OpenSim example (identical to ../shared's, tested below)
HYOID_COPY = REPO / "examples" / "hyoid" / "HYOID_1.2_ScaledStrenght_UpdatedInertia.osim"
#: the five muscles HYOID lacks (SPEC 2.2)
NOT_IN_HYOID = {"multifidus_cervicis_c4", "multifidus_cervicis_c6", "semispinalis_thoracis",
                "rectus_capitis_anterior", "rectus_capitis_lateralis"}


def _hyoid_max_forces() -> dict[str, float]:
    """max_isometric_force of every HYOID muscle, read with a regular expression (independent of
    the reader and of the regeneration tool)."""
    import re

    text = HYOID_COPY.read_text()
    out = {}
    for m in re.finditer(r'<(\w*Muscle\w*) name="([^"]+)">(.*?)</\1>', text, re.S):
        out[m.group(2)] = float(re.search(r"<max_isometric_force>([^<]+)<", m.group(3)).group(1))
    assert len(out) == 72
    return out


def test_fmax_is_hyoid_force_of_the_source_muscles_shared_among_parts(md):
    """SPEC 2.2 (revised): a muscle built from HYOID paths gets the sum of its HYOID source
    muscles' max_isometric_force, shared equally among its parts; left = right."""
    f = _hyoid_max_forces()
    pt = default_parts()
    for e in pt.muscles:
        if e.muscle in NOT_IN_HYOID:
            continue
        for side, suffix in (("R", ""), ("L", "_L")):
            ps = [p for p in md.parts if p.muscle == e.muscle and p.side == side]
            src = {p.hyoid_source for p in ps}
            assert "landmark" not in src, e.muscle
            want = sum(f[s + suffix] for s in src)
            for p in ps:
                assert p.fmax_N == pytest.approx(want / e.parts_per_side, rel=1e-6), p.name
                assert p.fmax_source.startswith("HYOID "), p.name
    # HYOID's shoulder-only acromial trapezius is not a source; the SCM takes both its heads
    trap = [p for p in md.parts if p.muscle == "trapezius" and p.side == "R"]
    assert sum(p.fmax_N for p in trap) == pytest.approx(f["trap_cl"], rel=1e-6)
    scm = [p for p in md.parts if p.muscle == "sternocleidomastoid" and p.side == "R"]
    assert sum(p.fmax_N for p in scm) == pytest.approx(f["stern_mast"] + f["cleid_mast"], rel=1e-6)


def test_fmax_of_muscles_hyoid_lacks_is_pcsa_times_group_median_stress(md):
    """SPEC 2.2 (revised): PCSA x the median F_max/PCSA of the HYOID-sourced muscles of the
    tuning group; CM-C4 (multifidus C4 alone) takes the posterior groups' median instead."""
    pt = default_parts()
    entry = {e.muscle: e for e in pt.muscles}
    right = [p for p in md.parts if p.side == "R"]
    stress = {}
    for mu, e in entry.items():
        if mu not in NOT_IN_HYOID:
            stress[mu] = sum(p.fmax_N for p in right if p.muscle == mu) / (e.pcsa_mm2 * 1e-6)
    posterior = ("SCap", "SCerv", "CM-C4", "CM-C6")
    for mu in NOT_IN_HYOID:
        g = entry[mu].tuning_group
        peers = [m for m in stress if entry[m].tuning_group == g] or \
            [m for m in stress if entry[m].tuning_group in posterior]
        med = float(np.median([stress[m] for m in peers]))
        ps = [p for p in md.parts if p.muscle == mu]
        assert len(ps) == 2 * entry[mu].parts_per_side
        for p in ps:
            assert p.fmax_N == pytest.approx(p.pcsa_m2 * med, rel=1e-6), p.name
            assert p.fmax_source.startswith("not in HYOID"), p.name
    # the SPEC's orders of magnitude: anterior (SCM group) about 0.7 MPa, posterior about 0.3
    rca = next(p for p in right if p.muscle == "rectus_capitis_anterior")
    mf6 = next(p for p in right if p.muscle == "multifidus_cervicis_c6")
    assert 0.6e6 < rca.fmax_N / rca.pcsa_m2 < 0.8e6
    assert 0.25e6 < mf6.fmax_N / mf6.pcsa_m2 < 0.4e6


@pytest.mark.skipif(not HAVE_SHARED, reason="../shared/data (HYOID) absent")
def test_shipped_hyoid_copy_is_the_source():
    assert HYOID_COPY.read_bytes() == (SHARED / "hyoid" / "HYOID_1.2_ScaledStrenght_UpdatedInertia.osim").read_bytes()


def test_paths_valid(md):
    n_expected = {"sternohyoid": 2, "sternothyroid": 2, "omohyoid": 3}
    for p in md.parts:
        assert p.n_elements == n_expected.get(p.muscle, 1), p.name
        first, last = p.elements[0], p.elements[-1]
        assert first.bodies[0] != last.bodies[-1], p.name
        # caudal attachment first
        assert BODIES.index(first.bodies[0]) < BODIES.index(last.bodies[-1]), p.name
        for i, e in enumerate(p.elements):
            assert len(e.bodies) >= 2 and e.points.shape == (len(e.bodies), 3)
            assert set(e.bodies) <= set(BODIES), p.name
            if e.bodies[0] == e.bodies[-1]:
                # only the omohyoid's inferior belly lies on one body (the torso)
                assert p.muscle == "omohyoid" and i == 0 and set(e.bodies) == {"torso"}
            for k in range(len(e.bodies) - 1):
                same = e.bodies[k] == e.bodies[k + 1]
                assert not (same and np.allclose(e.points[k], e.points[k + 1])), p.name
            assert np.all(np.abs(e.points) < 0.5)
        for lo, up in zip(p.elements[:-1], p.elements[1:]):
            assert lo.bodies[-1] == up.bodies[0]
            np.testing.assert_array_equal(lo.points[-1], up.points[0])
        if p.muscle in n_expected:
            assert first.bodies[0] == "torso" and last.bodies[-1] == "skull"
            assert last.bodies[0] == "C4"  # the hyoid point


def test_mirror_symmetry(md):
    n = len(md.parts) // 2
    for j in range(n):
        left, right = md.parts[j], md.parts[j + n]
        assert left.name[:-2] == right.name[:-2] and left.side == "L" and right.side == "R"
        assert left.method == right.method and left.path_kept == right.path_kept
        for el, er in zip(left.elements, right.elements, strict=True):
            assert el.bodies == er.bodies
            m = er.points * np.array([1.0, 1.0, -1.0])
            assert np.abs(el.points - m).max() < 1e-3
            np.testing.assert_array_equal(el.points, m)  # exact by construction


def test_lengths_plausible(md):
    o = md.body_origin_neutral()
    for p in md.parts:
        L = sum(np.linalg.norm(np.diff(o_pts(o, e), axis=0), axis=1).sum() for e in p.elements)
        assert 0.01 < L < 0.3, (p.name, L)


def o_pts(o, e):
    return np.array([o[b] + x for b, x in zip(e.bodies, e.points)])


# ------------------------------------------------------------------ against OpenSim (fixture)
def _rot(axis, a):
    x, y, z = axis
    k = np.array([[0, -z, y], [z, 0, -x], [-y, x, 0]], float)
    return np.eye(3) + np.sin(a) * k + (1 - np.cos(a)) * (k @ k)


def _fk(md, angles):
    """Body poses in the torso frame for joint angles (8, 3) in (fe, lb, ar) order."""
    R = {"torso": np.eye(3)}
    p = {"torso": np.zeros(3)}
    for i, j in enumerate(md.joints.values()):
        Rj = np.eye(3)
        for ax, a in zip(j.axes, angles[i]):
            Rj = Rj @ _rot(ax, a)
        R[j.child] = R[j.parent] @ Rj
        p[j.child] = p[j.parent] + R[j.parent] @ j.parent_pos - R[j.child] @ j.child_pos
    return R, p


@pytest.mark.skipif(not FIX.exists(), reason="OpenSim fixture not present")
def test_kept_paths_match_opensim_lengths(md):
    fx = np.load(FIX, allow_pickle=False)
    names = list(fx["muscle_names"])
    assert list(fx["joint_child"]) == [HYOID_BODY[b] for b in BODIES[1:]]
    worst = 0.0
    n_kept = 0
    for k in range(fx["joint_angle"].shape[0]):
        R, p = _fk(md, fx["joint_angle"][k])
        for part in md.parts:
            if not part.path_kept:
                continue
            n_kept += 1
            (e,) = part.elements
            w = np.array([p[b] + R[b] @ x for b, x in zip(e.bodies, e.points)])
            L = np.linalg.norm(np.diff(w, axis=0), axis=1).sum()
            hname = part.hyoid_source + ("_L" if part.side == "L" else "")
            d = abs(L - fx["muscle_length"][k, names.index(hname)])
            worst = max(worst, d)
            assert d < 1e-3, (part.name, fx["pose_labels"][k], d)
    assert n_kept > 20
    print(f"kept paths vs OpenSim: worst {worst * 1e3:.3f} mm")


@pytest.mark.skipif(not FIX.exists(), reason="OpenSim fixture not present")
def test_joint_geometry_matches_opensim(md):
    fx = np.load(FIX, allow_pickle=False)
    for i, j in enumerate(md.joints.values()):
        np.testing.assert_allclose(j.parent_pos, fx["joint_parent_offset"][i], atol=1e-6)
        np.testing.assert_allclose(j.child_pos, fx["joint_child_offset"][i], atol=1e-6)
    bn = list(fx["body_names"])
    for k in range(0, fx["joint_angle"].shape[0], 7):
        R, p = _fk(md, fx["joint_angle"][k])
        R0, p0 = fx["body_R"][k, bn.index("spine")], fx["body_pos"][k, bn.index("spine")]
        for b in BODIES[1:]:
            ib = bn.index(HYOID_BODY[b])
            np.testing.assert_allclose(p0 + R0 @ p[b], fx["body_pos"][k, ib], atol=1e-6)


# ------------------------------------------------------------------ regeneration (needs source)
needs_shared = pytest.mark.skipif(not HAVE_SHARED, reason="../shared/data (HYOID) absent")


def _regen_module():
    spec = importlib.util.spec_from_file_location("regen", REPO / "tools" / "regenerate_model_data.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules["regen"] = mod
    saved = list(sys.path)
    try:
        spec.loader.exec_module(mod)  # the tool puts the checkout's src/ first on sys.path ...
    finally:
        sys.path[:] = saved  # ... which must not leak into later tests (Dask workers inherit it)
    return mod


@needs_shared
def test_regeneration_is_byte_identical(tmp_path):
    mod = _regen_module()
    mod.generate(SHARED, tmp_path)
    d = resources.files("neckreflex.model").joinpath("data")
    for f in FILES:
        assert (tmp_path / f).read_bytes() == d.joinpath(f).read_bytes(), f


@needs_shared
def test_reader_against_fixture():
    from neckreflex.model.hyoid_reader import body_poses, read_osim, read_vtp

    m = read_osim(SHARED / "hyoid" / "HYOID_1.2_ScaledStrenght_UpdatedInertia.osim")
    assert len(m.bodies) == 15 and len(m.muscles) == 72 and len(m.bushings) == 8
    assert len(m.couplers) == 18
    pts, polys = read_vtp(SHARED / "hyoid" / "Geometry" / "cerv4.vtp")
    assert pts.shape == (142, 3) and len(polys) == 216
    if not FIX.exists():
        return
    fx = np.load(FIX, allow_pickle=False)
    cn = list(fx["coord_names"])
    bn = list(fx["body_names"])
    for k in range(0, fx["coords"].shape[0], 11):
        P = body_poses(m, dict(zip(cn, fx["coords"][k])))
        for i, b in enumerate(bn):
            np.testing.assert_allclose(P[b][1], fx["body_pos"][k, i], atol=1e-9)
            np.testing.assert_allclose(P[b][0], fx["body_R"][k, i], atol=1e-9)


@needs_shared
def test_packaged_muscle_table_is_the_source_table():
    """The parts and PCSA come from the shipped copy of ../shared/data/neck_muscles.csv."""
    shipped = resources.files("neckreflex.control").joinpath("data/neck_muscles.csv").read_bytes()
    assert shipped == (SHARED / "neck_muscles.csv").read_bytes()


def test_multifidus_pcsa_shared_equally_among_its_12_parts():
    """Multifidus cervicis, 450 mm2 in 12 parts (3 + 9): every part 37.5 mm2, 18.75 N by the
    reference's rule and the same F_max under the default rule (one stress for both groups)."""
    parts = [p for p in load_model_data().parts if p.muscle.startswith("multifidus_cervicis")]
    assert len(parts) == 24
    for p in parts:
        assert p.pcsa_m2 == pytest.approx(450e-6 / 12, rel=1e-6)
        assert p.fmax_pcsa_N == pytest.approx(450e-6 / 12 * 0.5e6, rel=1e-6)
        assert p.fmax_N == pytest.approx(parts[0].fmax_N, rel=1e-6)


def test_multifidus_medial_of_semispinalis(md):
    """Audit correction (docs/model-data.md): the deep multifidus starts medial of semispinalis
    on the thoracic transverse processes; semispinalis thoracis starts where HYOID starts its
    semispinalis cervicis (26 mm from the midline), not at the transverse-process tips."""
    semi = md.parts[md.part_index("semispinalis_cervicis_2_R")].elements[0]  # HYOID path
    assert semi.bodies[0] == "torso"
    z_semi = semi.points[0][2]
    for p in md.parts:
        if p.side == "R" and p.muscle == "multifidus_cervicis_c6":
            e = p.elements[0]
            assert e.bodies[0] == "torso" and 0.0 < e.points[0][2] < z_semi, p.name
        if p.side == "R" and p.muscle == "semispinalis_thoracis":
            tip = md.sites[f"T{4 + p.k}_transverse_R"].pos
            assert p.elements[0].points[0][2] < tip[2] - 0.005, p.name
