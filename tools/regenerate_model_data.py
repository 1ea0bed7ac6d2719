#!/usr/bin/env python
"""Regenerate the packaged head-neck model data from the HYOID source files.

Run from the repository root::

    python tools/regenerate_model_data.py [--source ../shared/data] [--out src/neckreflex/model/data]

Reads the HYOID OpenSim model (Mortensen, Vasavada & Merryweather, PLoS ONE 2018, e0199912;
built on Vasavada, Li & Delp, Spine 1998; MIT) and its bone meshes with
``neckreflex.model.hyoid_reader`` and writes, in the HYOID/OpenSim BODY frames (X anterior,
Y superior, Z right; metres, kg, s, rad):

    bodies.csv  joints.csv  sites.csv  meshes.csv  muscle_parts.csv  muscle_paths.csv
    meshes.npz  README.md  LICENSE-HYOID.txt

The method behind every number is documented in ``docs/model-data.md``. The output is
deterministic (fixed float formatting), so a test can compare a regeneration byte for byte.
"""

from __future__ import annotations

import argparse
import csv
import io
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "src"))

from neckreflex.control.parts import default_parts  # noqa: E402
from neckreflex.model.hyoid_reader import (  # noqa: E402
    OsimModel,
    body_poses,
    read_osim,
    read_vtp,
)

OSIM = "HYOID_1.2_ScaledStrenght_UpdatedInertia.osim"
SIGMA_MAX_PA = 0.5e6

# HYOID body -> our body. Everything welded to HYOID's "spine" becomes the torso.
BODY_MAP = {
    "spine": "torso", "ribcage": "torso", "rclavicle": "torso", "lclavicle": "torso",
    "rscapula": "torso", "lscapula": "torso",
    "cerv7": "C7", "cerv6": "C6", "cerv5": "C5", "cerv4": "C4", "cerv3": "C3",
    "cerv2": "C2", "cerv1": "C1", "skull": "skull", "jaw": "skull",
}
HYOID_OF = {"torso": "spine", "C7": "cerv7", "C6": "cerv6", "C5": "cerv5", "C4": "cerv4",
            "C3": "cerv3", "C2": "cerv2", "C1": "cerv1", "skull": "skull"}
BODIES = ["torso", "C7", "C6", "C5", "C4", "C3", "C2", "C1", "skull"]
CERV = ["C1", "C2", "C3", "C4", "C5", "C6", "C7"]
THOR = [f"T{i}" for i in range(1, 13)]

# our joint name, HYOID joint, HYOID bushing
JOINTS = [
    ("C7_T1", "auxt1jnt", "Spine_C7_Bushing"),
    ("C6_C7", "aux7jnt", "C7_C6_Bushing"),
    ("C5_C6", "aux6jnt", "C6_C5_Bushing"),
    ("C4_C5", "aux5jnt", "C5_C4_Bushing"),
    ("C3_C4", "aux4jnt", "C4_C3_Bushing"),
    ("C2_C3", "aux3jnt", "C3_C2_Bushing"),
    ("C1_C2", "aux2jnt", "C2_C1_Bushing"),
    ("C0_C1", "aux1jnt", "C1_skull_Bushing"),
]

# Range of motion, degrees, one side: (flexion, extension, lateral bending, axial rotation).
# Panjabi et al. 2001 (Spine 26:2692) numbers used where its abstract states them (C1-C2
# flexion 12.3, C0-C1 extension 20.2, C1-C2 axial rotation 56.7 read as the left+right total);
# the rest of the upper levels from Panjabi et al. 1988 (Spine 13:726, recalled values);
# lower levels: White & Panjabi 1990 representative ranges, flexion+extension split equally.
ROM_DEG = {
    "C0_C1": (3.5, 20.2, 5.5, 7.2, "ext: Panjabi et al. 2001 (abstract); flex, lb, ar: Panjabi "
             "et al. 1988 in vitro (recalled values, verify)"),
    "C1_C2": (12.3, 10.9, 6.7, 28.35, "flex: Panjabi et al. 2001 (abstract); ar: Panjabi 2001 "
             "56.7 deg read as left+right total (assumption); ext, lb: Panjabi et al. 1988 "
             "(recalled values, verify)"),
    "C2_C3": (5.0, 5.0, 10.0, 3.0, "White & Panjabi 1990 representative (flex+ext 10 split 50/50: estimate)"),
    "C3_C4": (7.5, 7.5, 11.0, 7.0, "White & Panjabi 1990 representative (flex+ext 15 split 50/50: estimate)"),
    "C4_C5": (10.0, 10.0, 11.0, 7.0, "White & Panjabi 1990 representative (flex+ext 20 split 50/50: estimate)"),
    "C5_C6": (10.0, 10.0, 8.0, 7.0, "White & Panjabi 1990 representative (flex+ext 20 split 50/50: estimate)"),
    "C6_C7": (8.5, 8.5, 7.0, 6.0, "White & Panjabi 1990 representative (flex+ext 17 split 50/50: estimate)"),
    "C7_T1": (4.5, 4.5, 4.0, 2.0, "White & Panjabi 1990 representative (flex+ext 9 split 50/50: estimate)"),
}

# Skull (head) inertia: Yoganandan et al. 2009 (J Biomech 42:1177), 4.42 kg,
# Ixx (anterior) 0.0215, Iyy (lateral) 0.0233, Izz (superior) 0.0155 kg m^2 -> OpenSim axes.
HEAD_MASS = 4.42
HEAD_I_OPENSIM = (0.0215, 0.0155, 0.0233)  # I_X (anterior), I_Y (superior), I_Z (lateral)
SPINOUS_Z = 0.003  # right-side attachments on the spinous process, 3 mm off the midline
TORSO_MASS = 10.0  # placeholder: the torso is welded to the world
TORSO_I = 0.1


def f6(x: float) -> str:
    """Fixed position format (1 um); never '-0.000000'."""
    s = f"{x:.6f}"
    return "0.000000" if s == "-0.000000" else s


def fe(x: float) -> str:
    s = f"{x:.6e}"
    return s.replace("-0.000000e+00", "0.000000e+00")


# --------------------------------------------------------------------------- geometry
@dataclass
class Mesh:
    name: str
    points: np.ndarray  # in our body frame

    @property
    def lo(self):
        return self.points.min(0)

    @property
    def hi(self):
        return self.points.max(0)

    @property
    def centre(self):
        return 0.5 * (self.lo + self.hi)

    @property
    def size(self):
        return self.hi - self.lo


@dataclass
class Geometry:
    src: Path
    model: OsimModel
    poses: dict  # HYOID body -> (R, p) in ground at neutral
    torso_of: dict  # HYOID torso body -> (R, p) in the spine frame
    meshes: dict[str, Mesh] = field(default_factory=dict)  # C1..C7, T1..T12, skull, ribcage...
    mesh_rows: list = field(default_factory=list)
    triangles: list = field(default_factory=list)  # (body, file, points in body, (n,3) index)

    def to_body(self, hbody: str, loc: np.ndarray) -> tuple[str, np.ndarray]:
        """HYOID (body, location) -> (our body, location in our body frame)."""
        body = BODY_MAP[hbody]
        if body == "torso":
            R, p = self.torso_of[hbody]
            return body, R @ loc + p
        return body, np.asarray(loc, float).copy()

    def ground(self, body: str, loc: np.ndarray) -> np.ndarray:
        R, p = self.poses[HYOID_OF[body]]
        return R @ loc + p

    def express(self, body: str, g: np.ndarray) -> np.ndarray:
        R, p = self.poses[HYOID_OF[body]]
        return R.T @ (g - p)


def _components(points: np.ndarray, polys: list[np.ndarray]) -> np.ndarray:
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    rows, cols = [], []
    for p in polys:
        rows.extend(p.tolist())
        cols.extend(np.roll(p, 1).tolist())
    n = len(points)
    a = coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(n, n))
    return connected_components(a, directed=False)[1]


def load_geometry(src: Path) -> Geometry:
    model = read_osim(src / "hyoid" / OSIM)
    poses = body_poses(model)
    torso_of = {}
    Rs, ps = poses["spine"]
    for hb, ob in BODY_MAP.items():
        if ob == "torso":
            R, p = poses[hb]
            torso_of[hb] = (Rs.T @ R, Rs.T @ (p - ps))
    geo = Geometry(src, model, poses, torso_of)
    gdir = src / "hyoid" / "Geometry"
    for hb, body in BODY_MAP.items():
        for mf in model.bodies[hb].meshes:
            pts, polys = read_vtp(gdir / mf)
            if body == "torso":
                R, p = torso_of[hb]
                pts_b = pts @ R.T + p
            else:
                R, p = np.eye(3), np.zeros(3)
                pts_b = pts
            geo.mesh_rows.append((body, mf, p, R))
            tri = np.array([(q[0], q[i], q[i + 1]) for q in polys for i in range(1, len(q) - 1)])
            geo.triangles.append((body, mf, pts_b, tri))
            if hb.startswith("cerv"):
                geo.meshes[body] = Mesh(mf, pts_b)
            elif hb == "skull":
                geo.meshes["skull"] = Mesh(mf, pts_b)
            elif hb == "jaw":
                geo.meshes["jaw"] = Mesh(mf, pts_b)
            elif hb == "spine":
                # tlspine: one connected component per vertebra (212 vertices) and per disc
                lab = _components(pts_b, polys)
                comps = [pts_b[lab == c] for c in range(lab.max() + 1)]
                verts = sorted([c for c in comps if len(c) > 100 and len(c) < 400],
                               key=lambda c: -c[:, 1].mean())
                for i, name in enumerate(THOR):
                    geo.meshes[name] = Mesh(f"tlspine.vtp[{name}]", verts[i])
                discs = sorted([c for c in comps if len(c) < 100], key=lambda c: -c[:, 1].mean())
                geo.meshes["disc_T1_T2"] = Mesh("tlspine.vtp[disc T1-T2]", discs[0])
            elif hb == "ribcage":
                lab = _components(pts_b, polys)
                geo.meshes["ribcage"] = Mesh(mf, pts_b)
                geo.ribcage_labels = lab
    return geo


# --------------------------------------------------------------------------- landmarks
def spinous_tip(m: Mesh, half_width: float = 0.005) -> np.ndarray:
    """Most posterior (min X) vertex within |Z| < half_width; Z set to 0 (midline)."""
    pts = m.points[np.abs(m.points[:, 2]) < half_width]
    p = pts[np.argmin(pts[:, 0])].copy()
    return p


def transverse_tip(m: Mesh) -> np.ndarray:
    """Most lateral (max Z, right side) vertex."""
    return m.points[np.argmax(m.points[:, 2])].copy()


def anterior_point(m: Mesh, half_width: float = 0.005) -> np.ndarray:
    pts = m.points[np.abs(m.points[:, 2]) < half_width]
    return pts[np.argmax(pts[:, 0])].copy()


def transfer(geo: Geometry, p: np.ndarray, a: str, b: str) -> np.ndarray:
    """Move a point on vertebra mesh ``a`` (in a's frame) to the same relative place on mesh
    ``b``: normalised bounding-box coordinates are kept, p_b = c_b + (p - c_a) * s_b / s_a."""
    ma, mb = geo.meshes[a], geo.meshes[b]
    return mb.centre + (p - ma.centre) * (mb.size / ma.size)


def nearest_vertex(m: Mesh, p: np.ndarray) -> np.ndarray:
    return m.points[np.argmin(np.linalg.norm(m.points - p, axis=1))].copy()


# --------------------------------------------------------------------------- muscles
@dataclass
class Part:
    name: str
    muscle: str
    k: int
    elements: list[list[tuple[str, np.ndarray]]]  # element -> points (body, xyz), origin first
    hyoid_source: str
    path_kept: bool
    method: str


RANK = {b: i for i, b in enumerate(BODIES)}

#: Tuning groups whose muscles act behind the spine (extensors), for the F_max fallback of a
#: group without any HYOID-sourced muscle (hyoid_fmax).
POSTERIOR_GROUPS = ("SCap", "SCerv", "CM-C4", "CM-C6")


def hyoid_fmax(parts: list[Part], model: OsimModel, pt) -> tuple[dict, dict]:
    """F_max per part of each muscle, N, and a one-line source (SPEC 2.2, revised).

    A muscle built from HYOID paths gets the sum of the ``max_isometric_force`` of its HYOID
    source muscles (the distinct ``hyoid_source`` of its parts; HYOID's scaled strengths,
    Mortensen et al. 2018), shared equally among its parts. The muscles HYOID lacks (sources
    'landmark') get PCSA x the median F_max/PCSA of the HYOID-sourced muscles of their tuning
    group; a group without any (CM-C4: multifidus C4 alone) takes the median over the
    HYOID-sourced muscles of all posterior groups (POSTERIOR_GROUPS) and says so.
    """
    by_muscle: dict[str, list[Part]] = {}
    for p in parts:
        by_muscle.setdefault(p.muscle, []).append(p)
    entry = {e.muscle: e for e in pt.muscles}
    total, why, stress = {}, {}, {}
    for mu, ps in by_muscle.items():
        src = sorted({p.hyoid_source for p in ps} - {"landmark"})
        if not src:
            continue
        if any(p.hyoid_source == "landmark" for p in ps):
            raise SystemExit(f"{mu}: some parts from HYOID, some from landmarks")
        f = [model.muscles[s].max_isometric_force for s in src]
        total[mu] = float(sum(f))
        stress[mu] = total[mu] / (entry[mu].pcsa_mm2 * 1e-6)
        n = entry[mu].parts_per_side
        why[mu] = (f"HYOID {' + '.join(f'{s} {v:.2f} N' for s, v in zip(src, f))} = "
                   f"{total[mu]:.2f} N / {n} part{'s' if n > 1 else ''}")
    for mu, ps in by_muscle.items():
        if mu in total:
            continue
        g = entry[mu].tuning_group
        peers = sorted(m for m in stress if entry[m].tuning_group == g)
        pool = f"tuning group {g}"
        if not peers:
            peers = sorted(m for m in stress if entry[m].tuning_group in POSTERIOR_GROUPS)
            pool = f"posterior groups {'/'.join(POSTERIOR_GROUPS)} (group {g} has no HYOID muscle)"
        med = float(np.median([stress[m] for m in peers]))
        total[mu] = entry[mu].pcsa_mm2 * 1e-6 * med
        n = entry[mu].parts_per_side
        why[mu] = (f"not in HYOID: PCSA {entry[mu].pcsa_mm2:g} mm2 x {med / 1e6:.4f} MPa (median "
                   f"F_max/PCSA of the {len(peers)} HYOID-sourced muscles of {pool}) = "
                   f"{total[mu]:.2f} N / {n} part{'s' if n > 1 else ''}")
    per_part = {mu: total[mu] / entry[mu].parts_per_side for mu in total}
    return per_part, why


def hyoid_path(geo: Geometry, name: str) -> list[tuple[str, np.ndarray]]:
    """A HYOID muscle's path in our bodies, ordered from the caudal to the cranial end."""
    p = [geo.to_body(pp.body, pp.location) for pp in geo.model.muscles[name].points]
    return p[::-1] if RANK[p[0][0]] > RANK[p[-1][0]] else p


def thoracic_point(geo: Geometry, p_torso: np.ndarray) -> str:
    """Which thoracic vertebra mesh a torso point is closest to."""
    best, bd = None, 1e9
    for t in THOR:
        d = np.linalg.norm(geo.meshes[t].points - p_torso, axis=1).min()
        if d < bd:
            best, bd = t, d
    return best


def build_parts(geo: Geometry) -> tuple[list[Part], dict]:
    """Right-side parts, in table order. Returns (parts, landmarks)."""
    M = geo.meshes
    parts: dict[str, list[Part]] = {}
    lm: dict[str, tuple[str, np.ndarray]] = {}

    def add(muscle, elements, src, kept, method):
        lst = parts.setdefault(muscle, [])
        els = []
        for e in elements:
            e = [(b, np.asarray(x, float)) for b, x in e]
            if RANK[e[0][0]] > RANK[e[-1][0]]:  # caudal attachment first
                e = e[::-1]
            els.append(e)
        lst.append(Part(f"{muscle}_{len(lst) + 1}_R", muscle, len(lst) + 1, els, src, kept,
                        method))

    def lvl(name):  # body for a level name
        return "torso" if name.startswith("T") else name

    # landmarks on every level
    # spinous tips at Z = 0 (landmark); right-side attachments on the lateral face of the
    # process, SPINOUS_Z to the right of the midline
    sp0 = {v: spinous_tip(M[v]) * np.array([1, 1, 0]) for v in CERV[1:] + THOR}
    sp = {v: x + np.array([0, 0, SPINOUS_Z]) for v, x in sp0.items()}
    tp = {v: transverse_tip(M[v]) for v in CERV + THOR}
    for v in CERV[1:]:
        lm[f"{v}_spinous"] = (v, sp0[v])
    for v in THOR[:6]:
        lm[f"{v}_spinous"] = ("torso", sp0[v])
        lm[f"{v}_transverse_R"] = ("torso", tp[v])
    lm["C1_transverse_R"] = ("C1", tp["C1"])
    lm["C1_anterior_arch"] = ("C1", anterior_point(M["C1"]))

    def move(p, a, b):
        return transfer(geo, p, a, b)

    # 1 sternocleidomastoid: sternal and clavicular heads, HYOID paths kept
    add("sternocleidomastoid", [hyoid_path(geo, "stern_mast")], "stern_mast", True,
        "HYOID path (sternal head)")
    add("sternocleidomastoid", [hyoid_path(geo, "cleid_mast")], "cleid_mast", True,
        "HYOID path (clavicular head)")

    # scalenes: HYOID cervical attachment transferred to the levels named by the table
    def spread(muscle, hname, levels, home):
        path = hyoid_path(geo, hname)
        (rb, rp), (cb, cp) = path[0], path[-1]
        assert cb == home, (hname, cb)
        for v in levels:
            if v == home:
                add(muscle, [path], hname, True, f"HYOID path ({home})")
            else:
                add(muscle, [[(rb, rp), (v, move(cp, home, v))]], hname, False,
                    f"HYOID path, {home} attachment transferred to {v}")

    spread("scalenus_posterior", "scalenus_post", ["C4", "C5", "C6"], "C5")
    spread("scalenus_medius", "scalenus_med", ["C2", "C3", "C4", "C5", "C6", "C7"], "C3")
    spread("scalenus_anterior", "scalenus_ant", ["C3", "C4", "C5", "C6"], "C4")

    # rectus capitis anterior (missing in HYOID): anterior lateral mass of C1 -> basiocciput
    c1 = M["C1"].points
    lat = c1[(c1[:, 2] > 0.010) & (c1[:, 2] < 0.025)]
    rca_c1 = lat[np.argmax(lat[:, 0])].copy()
    lcap_sk = hyoid_path(geo, "long_cap_sklc4")[-1][1]
    rca_sk = nearest_vertex(M["skull"], lcap_sk + np.array([-0.006, -0.002, 0.008]))
    add("rectus_capitis_anterior", [[("C1", rca_c1), ("skull", rca_sk)]], "landmark", False,
        "landmark: most anterior C1 vertex 10-25 mm lateral (lateral mass) -> skull vertex "
        "nearest to HYOID longus capitis insertion + (-6, -2, +8) mm (basiocciput)")

    # hyoid muscles: element 1 = HYOID path sternum -> hyoid-end (re-expressed in C4),
    # element 2 = hyoid-end -> mandible (HYOID suprahyoid mandibular attachment)
    mand_gh = hyoid_path(geo, "Geniohyoid")[-1][1]  # skull/jaw, mental spine
    mand_mh = hyoid_path(geo, "Mylohyoid_Post")[-1][1]  # skull/jaw, mylohyoid line
    lm["mandible_geniohyoid_R"] = ("skull", mand_gh)
    lm["mandible_mylohyoid_R"] = ("skull", mand_mh)

    def hyoid_muscle(muscle, hname, nparts, mandibles):
        path = hyoid_path(geo, hname)
        (ob, op), (hb, hp) = path[0], path[-1]
        g = geo.ground(hb, hp)
        hp4 = geo.express("C4", g)
        for k in range(nparts):
            dz = 0.005 * k  # second part: 5 mm more lateral at both ends (fibre spread)
            o = op + np.array([0, 0, dz])
            h = hp4 + np.array([0, 0, dz])
            add(muscle, [[(ob, o), ("C4", h)], [("C4", h), ("skull", mandibles[k])]], hname,
                False, "HYOID path, hyoid end moved from C3 to C4 (same neutral position); "
                "upper element to the HYOID suprahyoid mandibular attachment"
                + ("" if k == 0 else "; both ends 5 mm more lateral (estimate)"))

    hyoid_muscle("sternohyoid", "Sterno_hyoid", 2, [mand_gh, mand_mh])
    hyoid_muscle("sternothyroid", "SternoThyroid", 2, [mand_gh, mand_mh])
    # omohyoid: three elements (table: 3 elements, 1 part): inferior belly scapula ->
    # intermediate tendon (HYOID's Omo_hyoid origin, the pulley behind the clavicle; both on the
    # torso, so this element keeps a constant length), superior belly -> hyoid (C4), and the
    # upper element hyoid -> mandible
    om = hyoid_path(geo, "Omo_hyoid")
    (ob, op), (hb, hp) = om[0], om[-1]
    h4 = geo.express("C4", geo.ground(hb, hp))
    scap = read_torso_mesh(geo, "rscapula.vtp")
    sup_angle = hyoid_path(geo, "levator_scap")[0][1]
    acromion = hyoid_path(geo, "trap_acr")[0][1]
    scap_sup = nearest_vertex(scap, 0.5 * (sup_angle + acromion))
    lm["scapula_superior_border_R"] = ("torso", scap_sup)
    add("omohyoid", [[("torso", scap_sup), (ob, op)], [(ob, op), ("C4", h4)],
                     [("C4", h4), ("skull", mand_mh)]], "Omo_hyoid", False,
        "3 elements: scapula (rscapula vertex nearest to the midpoint of HYOID's levator "
        "scapulae and acromial trapezius scapular attachments) -> HYOID Omo_hyoid origin "
        "(intermediate tendon; torso-torso, constant length) -> hyoid end moved from C3 to C4 "
        "-> HYOID mylohyoid mandibular attachment")

    # longus colli superior oblique: TP C3-C5 -> anterior arch C1 (HYOID long_col_c1c5)
    lc = hyoid_path(geo, "long_col_c1c5")  # C5, C4, C2, C1
    add("longus_colli_superior_oblique",
        [[("C3", move(lc[1][1], "C4", "C3")), lc[2], lc[3]]], "long_col_c1c5", False,
        "HYOID long_col_c1c5 C4 point transferred to C3, then its C2 via point and C1 insertion")
    add("longus_colli_superior_oblique", [lc[1:]], "long_col_c1c5", False,
        "HYOID long_col_c1c5 from its C4 via point (C4 origin)")
    add("longus_colli_superior_oblique", [lc], "long_col_c1c5", True, "HYOID path (C5)")

    # longus colli vertical: bodies C2-C4 -> bodies C7-T3 (HYOID long_col_c1thx via points)
    lv = hyoid_path(geo, "long_col_c1thx")  # torso(T3), C7, C6, C5, C4, C3, C2, C1
    t_lv = thoracic_point(geo, lv[0][1])
    via = {b: x for b, x in lv[1:]}

    def lcv(upper, lower):
        order = ["C7", "C6", "C5", "C4", "C3", "C2"]
        pts = []
        if lower.startswith("T"):
            pts.append(("torso", move(lv[0][1], t_lv, lower) if lower != t_lv else lv[0][1]))
            pts += [(b, via[b]) for b in order[: order.index(upper) + 1]]
        else:
            pts += [(b, via[b]) for b in order[order.index(lower): order.index(upper) + 1]]
        return pts

    for up, lo in [("C2", "T3"), ("C3", "T2"), ("C4", "T1"), ("C4", "C7")]:
        add("longus_colli_vertical", [lcv(up, lo)], "long_col_c1thx", False,
            f"HYOID long_col_c1thx anterior body points from {up} down to {lo}"
            + (f" ({t_lv} origin transferred)" if lo.startswith("T") and lo != t_lv else ""))

    # longus colli inferior oblique: TP C5-C6 -> bodies T1-T2 (HYOID long_col_c5thx)
    li = hyoid_path(geo, "long_col_c5thx")  # torso x5, C7, C6, C5
    add("longus_colli_inferior_oblique", [li], "long_col_c5thx", True, "HYOID path (C5)")
    add("longus_colli_inferior_oblique", [li[3:7]], "long_col_c5thx", False,
        "HYOID long_col_c5thx from its 4th (upper thoracic) point to its C6 via point")

    # longus capitis: TP C3-C6 -> occipital (HYOID long_cap_sklc4: C4, C3, C2, C1, skull)
    lk = hyoid_path(geo, "long_cap_sklc4")
    c4o = lk[0][1]
    add("longus_capitis", [[("C3", move(c4o, "C4", "C3"))] + lk[2:]], "long_cap_sklc4", False,
        "HYOID C4 origin transferred to C3, HYOID via points above")
    add("longus_capitis", [lk], "long_cap_sklc4", True, "HYOID path (C4)")
    add("longus_capitis", [[("C5", move(c4o, "C4", "C5"))] + lk], "long_cap_sklc4", False,
        "HYOID C4 origin transferred to C5, then the HYOID path (C4 point as via point)")
    add("longus_capitis", [[("C6", move(c4o, "C4", "C6")), ("C5", move(c4o, "C4", "C5"))] + lk],
        "long_cap_sklc4", False,
        "HYOID C4 origin transferred to C6, via C5 (transferred) and the HYOID path")

    # levator scapulae: TP C1-C4 -> scapula (HYOID levator_scap, C2)
    ls = hyoid_path(geo, "levator_scap")
    sc, c2p = ls[0], ls[1][1]
    add("levator_scapulae", [[sc, ("C1", tp["C1"])]], "levator_scap", False,
        "HYOID scapular origin -> C1 transverse process tip (max-Z vertex of the C1 mesh)")
    add("levator_scapulae", [ls], "levator_scap", True, "HYOID path (C2)")
    add("levator_scapulae", [[sc, ("C3", move(c2p, "C2", "C3"))]], "levator_scap", False,
        "HYOID path, C2 attachment transferred to C3")
    add("levator_scapulae", [[sc, ("C4", move(c2p, "C2", "C4"))]], "levator_scap", False,
        "HYOID path, C2 attachment transferred to C4")

    # trapezius: skull -> clavicle, a fan of three over the superior nuchal line
    tc = hyoid_path(geo, "trap_cl")  # torso (clavicle), skull
    add("trapezius", [tc], "trap_cl", True, "HYOID trap_cl path")
    rcl = read_clavicle(geo)
    sk_mid = nearest_vertex(M["skull"], tc[1][1] * np.array([1, 1, 0.5]))
    sk_in = nearest_vertex(M["skull"], tc[1][1] * np.array([1.02, 1, 0.15]))
    cl_lat = nearest_vertex(rcl, tc[0][1] + np.array([-0.010, 0.0, 0.012]))
    add("trapezius", [[tc[0], ("skull", sk_mid)]], "trap_cl", False,
        "HYOID clavicle origin -> skull vertex nearest to the HYOID insertion at half its Z "
        "(more medial on the superior nuchal line)")
    add("trapezius", [[("torso", cl_lat), ("skull", sk_in)]], "trap_cl", False,
        "clavicle vertex 12 mm lateral of the HYOID origin -> skull vertex near the external "
        "occipital protuberance (HYOID insertion at 15% of its Z)")

    # semispinalis capitis: C4-C7 articular processes (HYOID semi_cap_sklc5) + thoracic
    s5 = hyoid_path(geo, "semi_cap_sklc5")
    st = hyoid_path(geo, "semi_cap_sklthx")
    for v in ["C4", "C5", "C6", "C7"]:
        if v == "C5":
            add("semispinalis_capitis", [s5], "semi_cap_sklc5", True, "HYOID path (C5)")
        else:
            add("semispinalis_capitis", [[(v, move(s5[0][1], "C5", v)), s5[1]]],
                "semi_cap_sklc5", False, f"HYOID semi_cap_sklc5, C5 origin transferred to {v}")
    add("semispinalis_capitis", [st], "semi_cap_sklthx", True,
        f"HYOID semi_cap_sklthx path (upper thoracic origin, nearest {thoracic_point(geo, st[0][1])})")

    # suboccipital muscles: HYOID paths kept
    add("rectus_capitis_posterior_minor", [hyoid_path(geo, "rectcap_post_min")],
        "rectcap_post_min", True, "HYOID path")
    add("rectus_capitis_posterior_major", [hyoid_path(geo, "rectcap_post_maj")],
        "rectcap_post_maj", True, "HYOID path")
    add("obliquus_capitis_superior", [hyoid_path(geo, "obl_cap_sup")], "obl_cap_sup", True,
        "HYOID path")

    # semispinalis cervicis: spinous C2-C5 -> TP T1-T4 (HYOID semi_cerv_c3thx)
    sc3 = hyoid_path(geo, "semi_cerv_c3thx")  # torso, C3
    t_sc = thoracic_point(geo, sc3[0][1])
    for v, t in [("C2", "T1"), ("C3", "T2"), ("C4", "T3"), ("C5", "T4")]:
        org = sc3[0][1] if t == t_sc else move(sc3[0][1], t_sc, t)
        ins = sc3[1][1] if v == "C3" else move(sc3[1][1], "C3", v)
        kept = v == "C3" and t == t_sc
        add("semispinalis_cervicis", [[("torso", org), (v, ins)]], "semi_cerv_c3thx", kept,
            "HYOID path" if kept else
            f"HYOID semi_cerv_c3thx: C3 insertion transferred to {v}, {t_sc} origin to {t}")

    # semispinalis thoracis (missing): spinous C6-C7 -> TP T5-T6. The thoracic origin sits
    # where HYOID puts the semispinalis origin on the transverse process (its semi_cerv_c3thx
    # origin, 26 mm from the midline on T2, transferred to T5/T6), not at the tip
    for v, t in [("C6", "T5"), ("C7", "T6")]:
        add("semispinalis_thoracis", [[("torso", move(sc3[0][1], t_sc, t)), (v, sp[v])]],
            "landmark", False,
            f"landmark: HYOID semi_cerv_c3thx {t_sc} origin (on the transverse process) "
            f"transferred to {t} -> {v} spinous tip (min-X vertex within 5 mm of the midline)")

    # splenius capitis: spinous C5-T3 -> mastoid (HYOID splen_cap_sklc6 / sklthx)
    s6 = hyoid_path(geo, "splen_cap_sklc6")
    stx = hyoid_path(geo, "splen_cap_sklthx")
    t_st = thoracic_point(geo, stx[0][1])
    for v in ["C5", "C6", "C7"]:
        if v == "C6":
            add("splenius_capitis", [s6], "splen_cap_sklc6", True, "HYOID path (C6)")
        else:
            add("splenius_capitis", [[(v, move(s6[0][1], "C6", v)), s6[1]]], "splen_cap_sklc6",
                False, f"HYOID splen_cap_sklc6, C6 origin transferred to {v}")
    for t in ["T1", "T2", "T3"]:
        if t == t_st:
            add("splenius_capitis", [stx], "splen_cap_sklthx", True, f"HYOID path ({t})")
        else:
            add("splenius_capitis", [[("torso", move(stx[0][1], t_st, t)), stx[1]]],
                "splen_cap_sklthx", False,
                f"HYOID splen_cap_sklthx, {t_st} origin transferred to {t}")

    # splenius cervicis: TP C1-C3 -> spinous T3-T5 (HYOID splen_cerv_c3thx)
    scx = hyoid_path(geo, "splen_cerv_c3thx")
    t_sx = thoracic_point(geo, scx[0][1])
    # levels: HYOID's C3 path is kept with its own thoracic origin (t_sx); C1 and C2 take the
    # other two of T3-T5, the highest cervical level from the lowest thoracic one
    others = [t for t in ("T3", "T4", "T5") if t != t_sx]
    for v, t in [("C1", others[-1]), ("C2", others[0]), ("C3", t_sx)]:
        org = scx[0][1] if t == t_sx else move(scx[0][1], t_sx, t)
        if v == "C1":
            ins = tp["C1"]
        elif v == "C3":
            ins = scx[1][1]
        else:
            ins = move(scx[1][1], "C3", v)
        kept = v == "C3" and t == t_sx
        add("splenius_cervicis", [[("torso", org), (v, ins)]], "splen_cerv_c3thx", kept,
            "HYOID path" if kept else
            f"HYOID splen_cerv_c3thx: {t_sx} origin to {t}, C3 insertion to {v}"
            + (" (C1 transverse tip)" if v == "C1" else ""))

    # longissimus capitis: TP C4-T4 -> mastoid (HYOID longissi_cap_sklc6)
    lc6 = hyoid_path(geo, "longissi_cap_sklc6")
    for v in ["C4", "C5", "C6", "C7"]:
        if v == "C6":
            add("longissimus_capitis", [lc6], "longissi_cap_sklc6", True, "HYOID path (C6)")
        else:
            add("longissimus_capitis", [[(v, move(lc6[0][1], "C6", v)), lc6[1]]],
                "longissi_cap_sklc6", False, f"HYOID path, C6 origin transferred to {v}")
    c7o = move(lc6[0][1], "C6", "C7")
    for t in ["T1", "T2", "T3", "T4"]:
        add("longissimus_capitis", [[("torso", tp[t]), ("C7", c7o), lc6[1]]],
            "longissi_cap_sklc6", False,
            f"landmark: {t} transverse tip -> via C7 (HYOID C6 origin transferred) -> HYOID "
            "mastoid insertion")

    # longissimus cervicis: TP C2-C6 -> TP T2-T6 (HYOID longissi_cerv_c4thx, thoracic chain)
    lq = hyoid_path(geo, "longissi_cerv_c4thx")  # torso x4, C4
    c4p = lq[-1][1]
    for v in ["C2", "C3", "C4", "C5", "C6"]:
        if v == "C4":
            add("longissimus_cervicis", [lq], "longissi_cerv_c4thx", True, "HYOID path (C4)")
        else:
            add("longissimus_cervicis", [lq[:-1] + [(v, move(c4p, "C4", v))]],
                "longissi_cerv_c4thx", False,
                f"HYOID thoracic origin and via points, C4 insertion transferred to {v}")

    # iliocostalis cervicis: posterior tubercles C4-C6 -> ribs (HYOID iliocost_cerv_c5rib)
    il = hyoid_path(geo, "iliocost_cerv_c5rib")
    for v in ["C4", "C5", "C6"]:
        if v == "C5":
            add("iliocostalis_cervicis", [il], "iliocost_cerv_c5rib", True, "HYOID path (C5)")
        else:
            add("iliocostalis_cervicis", [il[:-1] + [(v, move(il[-1][1], "C5", v))]],
                "iliocost_cerv_c5rib", False,
                f"HYOID rib origin and via point, C5 insertion transferred to {v}")

    # multifidus (missing): spinous -> articular/transverse processes 3 levels below
    ap5 = s5[0][1]  # HYOID semispinalis capitis C5 origin: the C5 articular process
    lm["C5_articular_R"] = ("C5", ap5)
    for v, w in [("C2", "C5"), ("C3", "C6"), ("C4", "C7")]:
        add("multifidus_cervicis_c4", [[(w, move(ap5, "C5", w)), (v, sp[v])]], "landmark", False,
            f"landmark: {w} articular process (HYOID semi_cap_sklc5 C5 origin transferred) -> "
            f"{v} spinous tip")
    # thoracic origins: the ROOT of the transverse process (multifidus fills the groove beside
    # the spinous processes, medial to semispinalis; it does not reach the TP tips): the
    # vertebra vertex nearest to the TP tip moved to half its distance from the midline
    root = {t: nearest_vertex(M[t], tp[t] * np.array([1.0, 1.0, 0.5])) for t in THOR[:4]}
    for v, ts in [("C5", ["T1", "T2", "T3"]), ("C6", ["T2", "T3", "T4"]),
                  ("C7", ["T2", "T3", "T4"])]:
        for t in ts:
            add("multifidus_cervicis_c6", [[("torso", root[t]), (v, sp[v])]], "landmark", False,
                f"landmark: {t} transverse process root (vertex nearest to the TP tip at half "
                f"its distance from the midline) -> {v} spinous tip")

    add("obliquus_capitis_inferior", [hyoid_path(geo, "obl_cap_inf")], "obl_cap_inf", True,
        "HYOID path")

    # rectus capitis lateralis (missing): C1 transverse process -> jugular process of skull
    c1tp = tp["C1"]
    g = geo.ground("C1", c1tp) + np.array([0.0, 0.012, -0.005])
    rcl_sk = nearest_vertex(M["skull"], geo.express("skull", g))
    add("rectus_capitis_lateralis", [[("C1", c1tp), ("skull", rcl_sk)]], "landmark", False,
        "landmark: C1 transverse tip -> skull vertex nearest to 12 mm above and 5 mm medial "
        "of it at neutral (jugular process)")

    checker = BoneChecker(geo)
    for lst in parts.values():
        for p in lst:
            if p.path_kept:
                continue
            vias = []
            for ei, e in enumerate(p.elements):
                p.elements[ei], added = checker.repair(e)
                vias += added
            if vias:
                p.method += "; via point(s) added around " + ", ".join(
                    sorted(set(v.replace(".vtp", "") for v in vias)))

    out = []
    for e in default_parts().muscles:
        got = parts.get(e.muscle, [])
        if len(got) != e.parts_per_side:
            raise SystemExit(f"{e.muscle}: built {len(got)} parts, table has {e.parts_per_side}")
        out.extend(got)
    return out, lm


END_CLEARANCE = 0.005  # crossings closer than this to a segment end are attachments
VIA_MARGIN = 0.002


def _segment_hits(a: np.ndarray, b: np.ndarray, v0, v1, v2) -> int:
    """Number of triangles the open segment a-b crosses (Moller-Trumbore), ignoring
    crossings within END_CLEARANCE of either end."""
    d = b - a
    L = float(np.linalg.norm(d))
    if L <= 2 * END_CLEARANCE:
        return 0
    d = d / L
    e1, e2 = v1 - v0, v2 - v0
    h = np.cross(d, e2)
    det = (e1 * h).sum(1)
    ok = np.abs(det) > 1e-14
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    sv = a - v0
    u = inv * (sv * h).sum(1)
    q = np.cross(sv, e1)
    v = inv * (q * d).sum(1)
    t = inv * (e2 * q).sum(1)
    hit = ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > END_CLEARANCE) & (t < L - END_CLEARANCE)
    return int(hit.sum())


class BoneChecker:
    """Straight path segments against the bone meshes at the neutral pose."""

    def __init__(self, geo: Geometry):
        self.geo = geo
        self.meshes = []
        for body, mf, pts, tri in geo.triangles:
            g = np.array([geo.ground(body, x) for x in pts])
            self.meshes.append((body, mf, g, g[tri[:, 0]], g[tri[:, 1]], g[tri[:, 2]]))

    def crossings(self, element: list[tuple[str, np.ndarray]]) -> list[tuple[int, int, int]]:
        """(segment index, mesh index, number of crossings) for every crossing."""
        w = [self.geo.ground(b, x) for b, x in element]
        out = []
        for i in range(len(w) - 1):
            for k, (_, _, _, v0, v1, v2) in enumerate(self.meshes):
                n = _segment_hits(w[i], w[i + 1], v0, v1, v2)
                if n:
                    out.append((i, k, n))
        return out

    def repair(self, element: list[tuple[str, np.ndarray]], max_via: int = 3):
        """Insert via points (fixed to the crossed bone) until no segment crosses a mesh:
        the via point is the segment point closest to the mesh vertices' centroid, pushed
        away from that centroid (perpendicular to the segment) in 1 mm steps until both new
        segments clear the mesh, plus VIA_MARGIN."""
        element = list(element)
        added = []
        for _ in range(max_via):
            cr = self.crossings(element)
            if not cr:
                break
            i, k, _ = cr[0]
            body, mf, g, v0, v1, v2 = self.meshes[k]
            a = self.geo.ground(*element[i])
            b = self.geo.ground(*element[i + 1])
            c = g.mean(0)
            d = (b - a) / np.linalg.norm(b - a)
            t = float(np.clip(np.dot(c - a, d), 0.0, np.linalg.norm(b - a)))
            p0 = a + t * d
            n = p0 - c
            n = n - np.dot(n, d) * d
            n = n / np.linalg.norm(n)
            for step in range(1, 61):
                p = p0 + n * (0.001 * step)
                if not (_segment_hits(a, p, v0, v1, v2) or _segment_hits(p, b, v0, v1, v2)):
                    p = p + n * VIA_MARGIN
                    break
            else:
                raise SystemExit(f"cannot route around {mf}")
            element.insert(i + 1, (body, self.geo.express(body, p)))
            added.append(mf)
        return element, added


def read_clavicle(geo: Geometry) -> Mesh:
    return read_torso_mesh(geo, "rclavicle.vtp")


def read_torso_mesh(geo: Geometry, name: str) -> Mesh:
    for body, mf, p, R in geo.mesh_rows:
        if mf == name:
            pts, _ = read_vtp(geo.src / "hyoid" / "Geometry" / mf)
            return Mesh(mf, pts @ R.T + p)
    raise KeyError(name)


# --------------------------------------------------------------------------- other tables
def mirror(x: np.ndarray) -> np.ndarray:
    return np.array([x[0], x[1], -x[2]])


def elliptic_cylinder_inertia(m: float, a: float, c: float, h: float) -> np.ndarray:
    """Solid elliptic cylinder, axis along Y, semi-axes a (X) and c (Z), height h."""
    return np.array([m * (c * c / 4 + h * h / 12), m * (a * a + c * c) / 4,
                     m * (a * a / 4 + h * h / 12)])


def joint_rows(geo: Geometry) -> list[dict]:
    model = geo.model
    rows = []
    for name, hj, hb in JOINTS:
        j = model.joints[hj]
        b = model.bushings[hb]
        rot = [a for a in j.axes if a.name.startswith("rotation")]
        axes = ["".join("XYZ"[int(np.argmax(np.abs(a.axis)))]) for a in rot]
        if axes != ["Z", "X", "Y"] or any(np.abs(a.axis).max() != 1 for a in rot):
            raise SystemExit(f"{hj}: unexpected rotation axes {axes}")
        for a in j.axes:
            if a.name.startswith("translation") and (a.coordinates or a.function(0.0) != 0.0):
                raise SystemExit(f"{hj}: non-constant translation")
        q = {c.name: c.default_value for jj in model.joints.values() for c in jj.coordinates}
        q0 = [a.function(q[a.coordinates[0]]) for a in rot]
        flex, ext, lb, ar, src = ROM_DEG[name]
        d = math.radians
        # signs (OpenSim frame): +Z rotation = extension, +X = right lateral bending,
        # +Y = left axial rotation
        rows.append({
            "joint": name, "parent": BODY_MAP[j.parent], "child": BODY_MAP[j.child],
            "hyoid_joint": hj, "hyoid_bushing": hb,
            "parent_x": j.parent_frame.translation[0], "parent_y": j.parent_frame.translation[1],
            "parent_z": j.parent_frame.translation[2],
            "child_x": j.child_frame.translation[0], "child_y": j.child_frame.translation[1],
            "child_z": j.child_frame.translation[2],
            "parent_rx": j.parent_frame.orientation[0], "parent_ry": j.parent_frame.orientation[1],
            "parent_rz": j.parent_frame.orientation[2],
            "child_rx": j.child_frame.orientation[0], "child_ry": j.child_frame.orientation[1],
            "child_rz": j.child_frame.orientation[2],
            "axis_order": "ZXY",
            "q0_fe": q0[0], "q0_lb": q0[1], "q0_ar": q0[2],
            "k_fe": b.rotational_stiffness[2], "c_fe": b.rotational_damping[2],
            "rom_neg_fe": -d(flex), "rom_pos_fe": d(ext),
            "k_lb": b.rotational_stiffness[0], "c_lb": b.rotational_damping[0],
            "rom_neg_lb": -d(lb), "rom_pos_lb": d(lb),
            "k_ar": b.rotational_stiffness[1], "c_ar": b.rotational_damping[1],
            "rom_neg_ar": -d(ar), "rom_pos_ar": d(ar),
            "source": f"geometry, k, c: HYOID {hj} / {hb}; ROM: {src}",
        })
    return rows


def body_rows(geo: Geometry, joints: list[dict]) -> list[dict]:
    model = geo.model
    meshes_of = {}
    for body, mf, _, _ in geo.mesh_rows:
        meshes_of.setdefault(body, []).append(mf)
    parent_of = {r["child"]: r["parent"] for r in joints}
    rows = [{
        "body": "torso", "parent": "world", "mass_kg": TORSO_MASS, "com": np.zeros(3),
        "I": np.array([TORSO_I, TORSO_I, TORSO_I, 0, 0, 0]),
        "mesh": ";".join(meshes_of["torso"]),
        "source": "HYOID spine+ribcage+clavicles+scapulae merged (frame: HYOID spine); welded "
                  "to the world, mass and inertia are placeholders that do not matter",
    }]
    for v in ["C7", "C6", "C5", "C4", "C3", "C2", "C1"]:
        hb = model.bodies[HYOID_OF[v]]
        # height: distance between the joint centres below and above, in this body's frame
        below = next(r for r in joints if r["child"] == v)
        above = next(r for r in joints if r["parent"] == v)
        p_lo = np.array([below["child_x"], below["child_y"], below["child_z"]])
        p_hi = np.array([above["parent_x"], above["parent_y"], above["parent_z"]])
        h = float(np.linalg.norm(p_hi - p_lo))
        size = geo.meshes[v].size
        I3 = elliptic_cylinder_inertia(hb.mass, size[0] / 2, size[2] / 2, h)
        rows.append({
            "body": v, "parent": parent_of[v], "mass_kg": hb.mass, "com": hb.mass_center,
            "I": np.concatenate([I3, np.zeros(3)]), "mesh": ";".join(meshes_of[v]),
            "source": "mass, COM: HYOID; inertia: estimate, solid elliptic cylinder of the HYOID "
                      f"mass, mesh bbox semi-axes {size[0] / 2 * 1e3:.1f} x {size[2] / 2 * 1e3:.1f}"
                      f" mm (AP x lateral), height {h * 1e3:.1f} mm (joint-centre spacing); "
                      "HYOID 0.02/0.08/0.02 placeholders replaced",
        })
    sk = model.bodies["skull"]
    rows.append({
        "body": "skull", "parent": parent_of["skull"], "mass_kg": HEAD_MASS, "com": sk.mass_center,
        "I": np.array([*HEAD_I_OPENSIM, 0, 0, 0]), "mesh": ";".join(meshes_of["skull"]),
        "source": "jaw welded; mass and principal inertia Yoganandan et al. 2009 (4.42 kg; "
                  "Ixx 0.0215 anterior, Iyy 0.0233 lateral, Izz 0.0155 superior -> OpenSim "
                  "X, Z, Y); COM: HYOID skull mass_center",
    })
    return rows


def site_rows(geo: Geometry, parts: list[Part], lm: dict) -> list[tuple]:
    M = geo.meshes
    rows = [("head_cg", "skull", geo.model.bodies["skull"].mass_center,
             "HYOID skull mass_center (kept as head CG)")]
    t1, disc = M["T1"], M["disc_T1_T2"]
    pts = t1.points
    sel = pts[(pts[:, 0] >= disc.lo[0]) & (pts[:, 0] <= disc.hi[0]) & (pts[:, 2] >= disc.lo[2])
              & (pts[:, 2] <= disc.hi[2]) & (pts[:, 1] >= disc.hi[1])]
    c = 0.5 * (sel.min(0) + sel.max(0))
    c[2] = 0.0
    rows.append(("T1_centre", "torso", c,
                 f"bbox centre of the {len(sel)} T1 vertices (tlspine.vtp component) inside the "
                 "footprint of the T1-T2 disc mesh and above it (the vertebral body); Z set to 0"))
    cs = spinous_tip(M["C7"])
    cs[2] = 0.0
    rows.append(("C7_spinous", "C7", cs, "most posterior vertex of rotatedcerv7.vtp within 5 mm "
                 "of the midline; Z set to 0"))
    rc = M["ribcage"].points
    lab = geo.ribcage_labels
    mid = (np.abs(rc[:, 2]) < 0.01) & (rc[:, 0] > -0.06)
    cand = np.where(mid)[0]
    top = cand[np.argmax(rc[cand, 1])]
    comp = rc[lab == lab[top]]
    cm = comp[np.abs(comp[:, 2]) < 0.01]
    sn = cm[np.argmax(cm[:, 1])].copy()
    sn[2] = 0.0
    rows.append(("sternal_notch", "torso", sn,
                 "highest vertex within 10 mm of the midline of the ribcage.vtp component "
                 "holding the highest anterior-midline vertex (manubrium); Z set to 0"))
    # hyoid: centroid of the right-side hyoid ends of HYOID's infra- and suprahyoid muscles
    ends = []
    for n in ["Sterno_hyoid", "Omo_hyoid", "Geniohyoid", "Mylohyoid_Post", "Mylohyoid_Ant",
              "Stylohyoid_Lat", "Stylohyoid_Med", "digastric_ant"]:
        for pp in geo.model.muscles[n].points:
            if pp.body in ("cerv1", "cerv3"):
                ends.append(geo.ground(BODY_MAP[pp.body], pp.location))
    h = geo.express("C4", np.mean(ends, axis=0))
    h[2] = 0.0
    rows.append(("hyoid", "C4", h, f"centroid of the {len(ends)} hyoid-end path points of HYOID's "
                 "right sternohyoid, omohyoid, geniohyoid, mylohyoid, stylohyoid, anterior "
                 "digastric (on cerv1/cerv3) at neutral, expressed in C4; Z set to 0"))
    for v in CERV:
        rows.append((f"{v}_centre", v, M[v].points.mean(0), f"mean of the {M[v].name} vertices"))
    have = {r[0] for r in rows}
    for k in sorted(lm):
        if k in have:
            continue
        b, x = lm[k]
        rows.append((k, b, x, "landmark used for muscle attachments (see docs/model-data.md)"))
    return rows


def sanity(parts_all: list[tuple[str, list]], table) -> None:
    pt = default_parts()
    names = [n for n, _ in parts_all]
    if tuple(names) != pt.names:
        raise SystemExit("part names/order differ from control.parts")
    for n, elements in parts_all:
        if elements[0][0][0] == elements[-1][-1][0]:
            raise SystemExit(f"{n}: origin and insertion on the same body")
        for e1, e2 in zip(elements[:-1], elements[1:]):
            if e1[-1][0] != e2[0][0] or not np.array_equal(e1[-1][1], e2[0][1]):
                raise SystemExit(f"{n}: series elements do not meet")
        for e in elements:
            if len(e) < 2:
                raise SystemExit(f"{n}: element with < 2 points")
            if e[0][0] == e[-1][0] and not (n.startswith("omohyoid") and e is elements[0]):
                raise SystemExit(f"{n}: element on a single body {e[0][0]}")
            for (b1, x1), (b2, x2) in zip(e[:-1], e[1:]):
                if b1 == b2 and np.allclose(x1, x2, atol=1e-6):
                    raise SystemExit(f"{n}: duplicated consecutive point")
            for b, _ in e:
                if b not in BODIES:
                    raise SystemExit(f"{n}: unknown body {b}")
    for s in ("L", "R"):
        for e in table:
            k = sum(1 for n in names if n.startswith(e.muscle + "_") and n.endswith("_" + s)
                    and n[len(e.muscle) + 1:-2].isdigit())
            if k != e.parts_per_side:
                raise SystemExit(f"{e.muscle} {s}: {k} parts, table {e.parts_per_side}")


# --------------------------------------------------------------------------- writing
def write_csv(path: Path, header: list[str], rows: list[list[str]], comments: list[str]) -> None:
    """CSV with leading '# ' comment lines, one header line, minimal quoting, LF endings."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(header)
    for r in rows:
        if len(r) != len(header):
            raise ValueError(f"{path.name}: row {r[0]} has {len(r)} fields, header {len(header)}")
        w.writerow(r)
    path.write_text("".join(f"# {c}\n" for c in comments) + buf.getvalue())


FRAME_NOTE = ("frames: HYOID/OpenSim body frames, X anterior, Y superior, Z right; SI units "
              "(m, kg, kg m^2, N, s, rad); lines starting with # are comments")


def quat(R: np.ndarray) -> np.ndarray:
    w = math.sqrt(max(0.0, 1 + R[0, 0] + R[1, 1] + R[2, 2])) / 2
    x = math.copysign(math.sqrt(max(0.0, 1 + R[0, 0] - R[1, 1] - R[2, 2])) / 2, R[2, 1] - R[1, 2])
    y = math.copysign(math.sqrt(max(0.0, 1 - R[0, 0] + R[1, 1] - R[2, 2])) / 2, R[0, 2] - R[2, 0])
    z = math.copysign(math.sqrt(max(0.0, 1 - R[0, 0] - R[1, 1] + R[2, 2])) / 2, R[1, 0] - R[0, 1])
    q = np.array([w, x, y, z])
    return q / np.linalg.norm(q)


def mirror_report(geo: Geometry) -> list[str]:
    """How far HYOID's own left muscles are from the mirror of its right ones (neutral)."""
    out = []
    worst = (0.0, "")
    for n, m in geo.model.muscles.items():
        if n.endswith("_L") or n + "_L" not in geo.model.muscles:
            continue
        ml = geo.model.muscles[n + "_L"]
        if len(ml.points) != len(m.points):
            out.append(f"{n}: {len(m.points)} right vs {len(ml.points)} left points")
            continue
        d = 0.0
        for pr, pl in zip(m.points, ml.points):
            gr = geo.poses[pr.body][0] @ pr.location + geo.poses[pr.body][1]
            gl = geo.poses[pl.body][0] @ pl.location + geo.poses[pl.body][1]
            d = max(d, float(np.linalg.norm(mirror(gr) - gl)))
        if d > worst[0]:
            worst = (d, n)
        if d > 1e-4:
            out.append(f"{n}: max {d * 1e3:.2f} mm")
    out.append(f"worst: {worst[1]} {worst[0] * 1e3:.3f} mm")
    return out


def generate(src: Path, out: Path) -> list[str]:
    shipped = REPO / "src" / "neckreflex" / "control" / "data" / "neck_muscles.csv"
    if (src / "neck_muscles.csv").read_bytes() != shipped.read_bytes():
        raise SystemExit(f"{shipped} differs from {src / 'neck_muscles.csv'}: copy the source "
                         "table into the package first (the parts and PCSA come from it)")
    geo = load_geometry(src)
    table = default_parts().muscles
    parts, lm = build_parts(geo)
    joints = joint_rows(geo)
    bodies = body_rows(geo, joints)
    sites = site_rows(geo, parts, lm)
    out.mkdir(parents=True, exist_ok=True)

    write_csv(out / "bodies.csv",
              ["body", "parent", "mass_kg", "com_x", "com_y", "com_z", "ixx", "iyy", "izz",
               "ixy", "ixz", "iyz", "mesh", "source"],
              [[b["body"], b["parent"], f"{b['mass_kg']:.6f}", *map(f6, b["com"]),
                *map(fe, b["I"]), b["mesh"], b["source"]] for b in bodies],
              ["bodies.csv - rigid bodies of the head-neck model, derived from HYOID (MIT)",
               FRAME_NOTE, "inertia about the COM in the body axes; mesh: ;-separated file "
               "names (frames in meshes.csv)"])
    jcols = ["joint", "parent", "child", "parent_x", "parent_y", "parent_z", "child_x", "child_y",
             "child_z", "parent_rx", "parent_ry", "parent_rz", "child_rx", "child_ry", "child_rz",
             "axis_order", "q0_fe", "q0_lb", "q0_ar"]
    for ax in ("fe", "lb", "ar"):
        jcols += [f"k_{ax}_Nm_per_rad", f"c_{ax}_Nms_per_rad", f"rom_neg_{ax}_rad",
                  f"rom_pos_{ax}_rad"]
    jcols += ["hyoid_joint", "hyoid_bushing", "source"]
    jrows = []
    for r in joints:
        row = [r["joint"], r["parent"], r["child"]]
        row += [f6(r[k]) for k in ("parent_x", "parent_y", "parent_z", "child_x", "child_y",
                                   "child_z", "parent_rx", "parent_ry", "parent_rz", "child_rx",
                                   "child_ry", "child_rz")]
        row += [r["axis_order"]] + [fe(r[k]) for k in ("q0_fe", "q0_lb", "q0_ar")]
        for ax in ("fe", "lb", "ar"):
            row += [f"{r['k_' + ax]:.6g}", f"{r['c_' + ax]:.6g}", f6(r["rom_neg_" + ax]),
                    f6(r["rom_pos_" + ax])]
        row += [r["hyoid_joint"], r["hyoid_bushing"], r["source"]]
        jrows.append(row)
    write_csv(out / "joints.csv", jcols, jrows,
              ["joints.csv - the 8 cervical joints (3 independent rotations each)", FRAME_NOTE,
               "joint centre: parent offset (parent_x/y/z, parent frame); the child rotates about "
               "its offset point child_x/y/z (child frame); orientations: body-fixed XYZ Euler",
               "axis_order ZXY: rotation 1 about Z = flexion-extension (fe; + = extension), "
               "2 about X = lateral bending (lb; + = right), 3 about Y = axial rotation (ar; "
               "+ = left)", "q0_*: joint angles at HYOID's default coordinates (neutral pose); "
               "k, c: HYOID linear bushing; rom: one-sided range of motion (see source)"])
    write_csv(out / "sites.csv", ["site", "body", "x", "y", "z", "source"],
              [[n, b, *map(f6, x), s] for n, b, x, s in sites],
              ["sites.csv - named points", FRAME_NOTE])
    write_csv(out / "meshes.csv", ["body", "mesh", "x", "y", "z", "qw", "qx", "qy", "qz"],
              [[b, mf, *map(f6, p), *[f"{v:.8f}" for v in quat(R)]]
               for b, mf, p, R in geo.mesh_rows],
              ["meshes.csv - pose of each HYOID mesh (Geometry/*.vtp; triangles in meshes.npz) in its body",
               FRAME_NOTE, "q = rotation mesh frame -> body frame (w, x, y, z)"])
    write_meshes_npz(out / "meshes.npz", src / "hyoid" / "Geometry", [mf for _, mf, _, _ in geo.mesh_rows])

    # both sides: left = mirror of the right (Z -> -Z)
    pt = default_parts()
    right = {p.name: p for p in parts}
    fmax_of, fmax_why = hyoid_fmax(parts, geo.model, pt)
    all_parts = []
    prow, mrow = [], []
    for j, name in enumerate(pt.names):
        side = "L" if pt.side[j] == 0 else "R"
        base = name[:-2]
        p = right[base + "_R"]
        elements = p.elements if side == "R" else [[(b, mirror(x)) for b, x in e]
                                                   for e in p.elements]
        all_parts.append((name, elements))
        pcsa = pt.pcsa_m2[j]
        prow.append([name, p.muscle, side, str(p.k), str(len(elements)), f"{pcsa:.6e}",
                     f"{fmax_of[p.muscle]:.6f}", f"{pcsa * SIGMA_MAX_PA:.6f}",
                     fmax_why[p.muscle], p.hyoid_source, "true" if p.path_kept else "false",
                     p.method])
        for ei, e in enumerate(elements, start=1):
            for k, (b, x) in enumerate(e):
                mrow.append([name, str(ei), str(k), b, *map(f6, x)])
    sanity(all_parts, table)
    for r in prow:
        if abs(float(r[7]) - float(r[5]) * SIGMA_MAX_PA) > 1e-3:
            raise SystemExit(f"{r[0]}: fmax_pcsa != pcsa * 0.5 MPa")
    write_csv(out / "muscle_parts.csv",
              ["part", "muscle", "side", "k", "n_elements", "pcsa_m2", "fmax_N", "fmax_pcsa_N",
               "fmax_source", "hyoid_source", "path_kept", "method"], prow,
              ["muscle_parts.csv - the 188 parts (names and order of neckreflex.control.parts)",
               "pcsa_m2: table PCSA / parts; fmax_N (default, SPEC 2.2 revised): the sum of the "
               "muscle's HYOID source muscles' max_isometric_force shared equally among its parts, "
               "or, for the muscles HYOID lacks, pcsa_m2 x the median F_max/PCSA of the "
               "HYOID-sourced muscles of the tuning group (fmax_source says which); fmax_pcsa_N: "
               "the reference study's rule pcsa_m2 * 0.5 MPa (plant option fmax_source = 'pcsa')",
               "hyoid_source: HYOID muscle the part's geometry came from (right side) or 'landmark'",
               "path_kept: the part's whole path is exactly that HYOID muscle's path points "
               "(right: HYOID's right muscle; left: its mirror)", "method: for the right side; "
               "the left side is the exact mirror (Z -> -Z) of the right"])
    write_csv(out / "muscle_paths.csv", ["part", "element", "point", "body", "x", "y", "z"], mrow,
              ["muscle_paths.csv - path points of every part, origin first", FRAME_NOTE,
               "element: 1; hyoid parts run as series elements from the torso up to the hyoid "
               "point (fixed to C4) and on to the mandible (skull): sternohyoid/sternothyroid "
               "1 = sternum -> hyoid, 2 = hyoid -> mandible; omohyoid 1 = scapula -> "
               "intermediate tendon (both torso), 2 = -> hyoid, 3 = hyoid -> mandible",
               "points are in the frame of their body; left parts mirror the right (Z -> -Z)"])
    (out / "README.md").write_text(README)
    (out / "LICENSE-HYOID.txt").write_text(license_text(src))
    return mirror_report(geo)


def license_text(src: Path) -> str:
    lic = (src / "hyoid" / "license").read_text().strip()
    return (
        "The files in this folder are derived from the HYOID head-neck model\n"
        "(HYOID_1.2_ScaledStrenght_UpdatedInertia.osim and its Geometry/*.vtp meshes),\n"
        "downloaded from https://simtk.org/projects/neckdynamics (project \"Musculoskeletal\n"
        "Model of Head and Neck Suitable for Dynamic Simulations\").\n\n"
        "Credits: Jonathan Mortensen, University of Utah, Department of Mechanical Engineering.\n\n"
        "Citations:\n"
        "  Mortensen J, Vasavada A, Merryweather A. The inclusion of hyoid muscles improve moment\n"
        "  generating capacity and dynamic simulations in musculoskeletal models of the head and\n"
        "  neck. PLoS ONE 2018;13(6):e0199912.\n"
        "  Vasavada AN, Li S, Delp SL. Influence of muscle morphometry and moment arms on the\n"
        "  moment-generating capacity of human neck muscles. Spine 1998;23(4):412-422.\n\n"
        "The HYOID model is distributed under the following licence:\n\n" + lic + "\n"
    )


def write_meshes_npz(path: Path, gdir: Path, files: list[str]) -> None:
    """Bone meshes for drawing: per file ``<stem>_vertices`` (n, 3) float32 in metres (mesh
    frame) and ``<stem>_faces`` (m, 3) int32 triangles (polygons fan-triangulated).
    Deterministic (numpy writes fixed zip timestamps)."""
    from neckreflex.model.hyoid_reader import read_vtp

    arrays = {}
    for f in sorted(set(files)):
        pts, polys = read_vtp(gdir / f)
        tris = [(p[0], p[i], p[i + 1]) for p in polys for i in range(1, len(p) - 1)]
        stem = f.rsplit(".", 1)[0]
        arrays[f"{stem}_vertices"] = pts.astype(np.float32)
        arrays[f"{stem}_faces"] = np.array(tris, dtype=np.int32).reshape(-1, 3)
    np.savez_compressed(path, **arrays)


README = """\
# Packaged head-neck model data

Derived from the HYOID OpenSim head-neck model (Mortensen, Vasavada & Merryweather,
PLoS ONE 2018, e0199912; built on Vasavada, Li & Delp, Spine 1998), MIT licence: see
`LICENSE-HYOID.txt`. Regenerate with `python tools/regenerate_model_data.py --source
../shared/data`; method and sources: `docs/model-data.md`. Load with
`neckreflex.model.data.load_model_data()`.

* Frames: every coordinate is in the HYOID/OpenSim frame of the body it belongs to
  (X anterior, Y superior, Z right). At HYOID's neutral pose all body frames are parallel.
  The torso frame is HYOID's `spine` frame (clavicle, scapula and ribcage points are
  transformed into it).
* Units: SI (m, kg, kg m^2, N, N m/rad, N m s/rad, rad).
* CSV: one header line; lines starting with `#` before it are comments (readers skip them).

| file | one row per |
|---|---|
| `bodies.csv` | body: parent, mass, COM, inertia about the COM (body axes), meshes, source |
| `joints.csv` | joint: parent/child, joint centre in both frames, axis order, neutral angles, bushing k and c, ROM per axis, source |
| `sites.csv` | named point: body, position, how it was found |
| `meshes.csv` | HYOID mesh file: its pose in our body |
| `meshes.npz` | the bone meshes' triangles (`<stem>_vertices` float32 m, `<stem>_faces` int32), for drawing only |
| `muscle_parts.csv` | part (188, order of `neckreflex.control.parts`): muscle, side, PCSA, F_max, source, method |
| `muscle_paths.csv` | path point: part, element, index, body, position |
"""


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--source", type=Path, default=REPO / ".." / "shared" / "data")
    ap.add_argument("--out", type=Path, default=REPO / "src" / "neckreflex" / "model" / "data")
    ap.add_argument("--quiet", action="store_true")
    a = ap.parse_args(argv)
    rep = generate(a.source.resolve(), a.out)
    if not a.quiet:
        print(f"wrote {a.out}")
        print("HYOID left vs mirrored right (neutral):")
        for line in rep:
            print("  " + line)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
