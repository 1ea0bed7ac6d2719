"""Isometric neck strength at C7–T1 (SPEC §4.4), static computation.

Method
------
* The cervical spine and the skull are locked into one rigid "upper" body at the neutral
  posture; the torso is fixed. The head support that opposes the exertion only supplies the
  reaction: it does not change the muscle moment, so no simulation is needed.
* At neutral every element has λ = 1 and v = 0, so its tension is F = F_max · a (f_L(1) = 1,
  f_V(0) = 1, f_PE(1) = 0).
* The net load of a tension T on the locked upper body comes only from the path segments that
  join a torso point to an upper-body point: at the upper-body end p_u it is
  f = T · (p_t − p_u)/|p_t − p_u|. Segments with both ends on the upper body (e.g. C2 → skull,
  or the upper element hyoid point → mandible of a hyoid part) are internal and cancel; the
  series element of a hyoid part transmits its tension through its lower (sternum/scapula →
  hyoid point on C4) element.
* The moment M = Σ (p_u − P) × f is resolved at P = midpoint of the C7 spinous process tip
  (site ``C7_spinous``) and the sternal notch (``sternal_notch``), in the J211 frame, and
  reported under anatomical names: flexion = −M_y, right lateral bending = +M_x, right axial
  rotation = +M_z (J211: x anterior, y right, z inferior; a positive rotation about +y lifts
  the face = extension).
* **Agonist** of an exertion (flexion, extension, right/left lateral bending, right/left axial
  rotation; SPEC §4.4 adds axial rotation): a part whose own
  moment component about the exertion axis, at a = 1, has the exertion's sign (strictly; parts
  with zero moment, e.g. entirely internal ones, are not agonists). Agonists get a = 1, all
  others a = 0. Off-axis components of the agonists' sum are reported too, and each muscle's
  moment and share of the exertion (``by_muscle``, both sides together).
* Moment arms at neutral (``moment_arms_neutral``): r = −∂L/∂θ at C7–T1 and C0–C1 of every
  right part (:func:`part_moment_arms`) beside HYOID's OpenSim value (packaged audit table
  ``data/moment_arms_neutral.csv``). They are about the joint centre, one joint moving; the
  strength moments are about the resolution point with the whole neck locked, so the two differ
  by the moment of the part's net force about the offset between the two points.
* Synergy check: a = w_i(α) (tuning weights of each part's group) with α = 0° (perturbation
  forward, i.e. load φ_load = 180° pulling the head backward: the head must be held by the
  flexors; SCM/sternohyoid patterns peak there) and α = 180° (load 0°, extensors).
"""

from __future__ import annotations

import numpy as np

from neckreflex.model.builder import WORLD_TO_J211

VOLUNTEERS = {
    "Vasavada 2001": {"flexion": (30, 5), "extension": (52, 11), "lateral_bending": (36, 8),
                      "axial_rotation": (15, 4)},
    "Jordan 1999": {"flexion": (30, 9), "extension": (55, 14)},
    "Cagnie 2007": {"flexion": (24, 6), "extension": (36, 8)},
    "Fice 2014": {"flexion": (30, 6), "extension": (51, 11), "lateral_bending": (32, 9),
                  "axial_rotation": (13, 5)},
}
#: anatomical moment from a J211 moment vector: (flexion, right lateral bending, right axial rot.)
J211_TO_ANAT = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
EXERTIONS = {"flexion": (0, +1), "extension": (0, -1), "lateral_bending_right": (1, +1),
             "lateral_bending_left": (1, -1), "axial_rotation_right": (2, +1),
             "axial_rotation_left": (2, -1)}


def unit_moments_from_paths(paths, torso_flags, P):
    """Anatomical moment per newton of tension, for each part.

    paths: list (per part) of lists (per element) of (n_pt, 3) J211 points; torso_flags: the
    same nesting with a bool per point (True = torso). Returns (n_parts, 3) N m/N."""
    out = np.zeros((len(paths), 3))
    for j, (els, flags) in enumerate(zip(paths, torso_flags)):
        m = np.zeros(3)
        for pts, fl in zip(els, flags):
            pts = np.asarray(pts, float)
            for i in range(len(pts) - 1):
                a, b = pts[i], pts[i + 1]
                if fl[i] == fl[i + 1]:
                    continue  # both on the torso or both on the locked upper body
                pu, pt = (b, a) if fl[i] else (a, b)
                u = (pt - pu) / np.linalg.norm(pt - pu)
                m += np.cross(pu - P, u)
        out[j] = J211_TO_ANAT @ m
    return out


def plant_unit_moments(plant=None):
    """Unit moments (n_parts, 3) of the built model at neutral, and the resolution point."""
    if plant is None:
        from neckreflex.model.plant import Plant

        plant = Plant()
    plant.reset()
    m, d = plant.model, plant.data
    torso_id = plant.info.body_id["torso"]
    P = 0.5 * (plant.site_position("C7_spinous") + plant.site_position("sternal_notch"))
    paths = [[] for _ in range(plant.info.n_parts)]
    flags = [[] for _ in range(plant.info.n_parts)]
    for e in range(plant.info.n_elements):
        adr, num = m.tendon_adr[e], m.tendon_num[e]
        sids = m.wrap_objid[adr:adr + num]
        pts = np.array([WORLD_TO_J211 @ (d.site_xpos[s] - plant.info.t1_world) for s in sids])
        fl = [bool(m.site_bodyid[s] == torso_id) for s in sids]
        part = plant.info.elem_part[e]
        paths[part].append(pts)
        flags[part].append(fl)
    return unit_moments_from_paths(paths, flags, P), P


def _tuning_part_weights(alpha_deg, parts, tuning=None):
    """Per-part tuning weights w(α) (SPEC §3.1) of ``tuning`` (default: the shipped table)."""
    from neckreflex.control.tuning import TuningTable

    table = TuningTable.default() if tuning is None else tuning
    return np.asarray(table.part_weights(alpha_deg, parts)), f"{table.label} ({table.origin})"


def _hyoid_table():
    """{(part, joint): (HYOID muscle, analogue, reason, HYOID r [m] x3)} from the audit table."""
    import csv
    from importlib import resources

    text = resources.files("neckreflex.model").joinpath("data/moment_arms_neutral.csv").read_text()
    out = {}
    for r in csv.DictReader(x for x in text.splitlines() if not x.startswith("#")):
        out[(r["part"], r["joint"])] = (r["hyoid_muscle"], r["analogue"], r["reason"],
                                        [1e-3 * float(r[f"hyoid_r_{a}_mm"]) for a in MOMENT_ARM_AXES])
    return out


def strength(plant=None, tuning=None) -> dict:
    """Isometric strengths, per-muscle shares, moment arms and synergy moments (JSON-able, N m).

    ``tuning``: the TuningTable of the synergy check (default: the shipped reconstructed one)."""
    if plant is None:
        from neckreflex.model.plant import Plant

        plant = Plant()
    U, P = plant_unit_moments(plant)
    fmax = np.zeros(plant.info.n_parts)
    # part tension = F_max of the part (series elements carry the same force)
    fmax[plant.info.elem_part] = np.asarray(plant.elem_fmax, float)  # options' F_max rule and scale
    M = U * fmax[:, None]  # (n, 3) anatomical moment of each part at a = 1
    names = plant.info.part_names
    muscle_of = [n.rsplit("_", 2)[0] for n in names]
    out = {"resolution_point_j211_m": P.tolist(), "units": "N m", "exertions": {}}
    arms = part_moment_arms(plant)
    # the same agonists' moment about the C7-T1 joint centre (only C7-T1 rotating): F * r,
    # anatomical signs (flexion = -fe, right bending = +lb, right rotation = -ar)
    M_joint = arms["C7_T1"] * np.array([-1.0, 1.0, -1.0]) * fmax[:, None]
    for ex, (axis, sign) in EXERTIONS.items():
        ag = sign * M[:, axis] > 0
        tot = M[ag].sum(axis=0)
        by = {}
        for j in np.flatnonzero(ag):
            d = by.setdefault(muscle_of[j], {"moment_Nm": 0.0, "n_parts": 0})
            d["moment_Nm"] += float(sign * M[j, axis])
            d["n_parts"] += 1
        for d in by.values():
            d["share"] = d["moment_Nm"] / float(sign * tot[axis])
        out["exertions"][ex] = {
            "moment_Nm": float(sign * tot[axis]),
            "anatomical_vector_Nm": dict(zip(("flexion", "lateral_bending", "axial_rotation"),
                                             map(float, tot))),
            "moment_about_C7_T1_joint_centre_Nm": float(sign * M_joint[ag, axis].sum()),
            "n_agonists": int(ag.sum()),
            "agonists": [names[j] for j in np.flatnonzero(ag)],
            "by_muscle": dict(sorted(by.items(), key=lambda kv: -kv[1]["moment_Nm"])),
        }
    syn = {}
    for label, alpha in (("flexors_alpha_0", 0.0), ("extensors_alpha_180", 180.0)):
        w, src = _tuning_part_weights(alpha, plant.parts, tuning)
        Mw = M * np.clip(w, 0, 1)[:, None]
        tot = Mw.sum(axis=0)
        by = {}
        for j in np.flatnonzero(w > 0):
            d = by.setdefault(muscle_of[j], {"flexion_Nm": 0.0, "weight": float(w[j])})
            d["flexion_Nm"] += float(Mw[j, 0])
        syn[label] = {"alpha_deg": alpha, "weights_from": src,
                      "anatomical_vector_Nm": dict(zip(("flexion", "lateral_bending",
                                                        "axial_rotation"), map(float, tot))),
                      "by_muscle": dict(sorted(by.items(), key=lambda kv: -abs(kv[1]["flexion_Nm"])))}
    out["synergy"] = syn
    # neutral moment arms of each right part (left mirrors: lb, ar change sign) beside HYOID's
    hy = _hyoid_table()
    ma = {}
    for j, n in enumerate(names):
        if not n.endswith("_R"):
            continue
        e = {"fmax_N": float(fmax[j])}
        for jn in MOMENT_ARM_JOINTS:
            hm, ana, why, hr = hy[(n, jn)]
            e[jn] = {"model_m": dict(zip(MOMENT_ARM_AXES, map(float, arms[jn][j]))),
                     ("hyoid_m" if hm else "analogue_m"): dict(zip(MOMENT_ARM_AXES, hr)),
                     ("hyoid_muscle" if hm else "analogue"): hm or ana}
            if why:
                e[jn]["difference_reason"] = why
        ma[n] = e
    out["moment_arms_neutral"] = {
        "definition": "r = -dL/dtheta at one joint, others neutral; fe + = extension, lb + = "
                      "right lateral bending, ar + = LEFT axial rotation (HYOID joint axes); "
                      "right-side parts, the left side mirrors (lb, ar change sign); HYOID "
                      "values from OpenSim 4.6",
        "parts": ma}
    ex = out["exertions"]
    out["flexion_Nm"] = ex["flexion"]["moment_Nm"]
    out["extension_Nm"] = ex["extension"]["moment_Nm"]
    out["lateral_bending_Nm"] = ex["lateral_bending_right"]["moment_Nm"]
    out["axial_rotation_Nm"] = ex["axial_rotation_right"]["moment_Nm"]
    out["synergy_flexion_Nm"] = syn["flexors_alpha_0"]["anatomical_vector_Nm"]["flexion"]
    out["synergy_extension_Nm"] = -syn["extensors_alpha_180"]["anatomical_vector_Nm"]["flexion"]
    out["volunteers_male_Nm_mean_sd"] = {k: {e: list(v) for e, v in d.items()}
                                         for k, d in VOLUNTEERS.items()}
    vas = VOLUNTEERS["Vasavada 2001"]
    out["within_vasavada_2001_1sd"] = {
        k: bool(abs(out[f"{k}_Nm"] - vas[k][0]) <= vas[k][1])
        for k in ("flexion", "extension", "lateral_bending", "axial_rotation")}
    out["note"] = ("cervical spine + skull locked at neutral; F = F_max*a (lambda = 1, v = 0); "
                   "moment at the midpoint of the C7 spinous tip and the sternal notch; "
                   "tuning weights are the RECONSTRUCTED default table")
    return out


#: joints whose moment arms the geometry audit reports (docs/model-data.md)
MOMENT_ARM_JOINTS = ("C7_T1", "C0_C1")
MOMENT_ARM_AXES = ("fe", "lb", "ar")
MOMENT_ARM_STEP = 1e-4  # rad, central difference


def part_moment_arms(plant=None, joints=MOMENT_ARM_JOINTS, h=MOMENT_ARM_STEP):
    """Moment arms at neutral, r = -dL/dtheta (m), of every part at each of ``joints``.

    theta is the hinge angle of ONE joint about one axis (fe, lb, ar: joints.csv order and
    OpenSim signs: + extension, + right lateral bending, + LEFT axial rotation), all other
    hinges at neutral; L is the part's length (sum of its series elements). r > 0 means the
    part's tension moves the joint in the + direction of the axis (r_fe > 0: extensor). The same
    definition is used for HYOID in OpenSim (tools/make_opensim_fixture.py --moment-arms).
    Returns {joint: (n_parts, 3) array}."""
    if plant is None:
        from neckreflex.model.plant import Plant

        plant = Plant()
    plant.reset()
    q0 = plant.joint_coordinates()
    levels = list(plant.info.levels)
    out = {}
    try:
        for jn in joints:
            i = levels.index(jn)
            r = np.zeros((plant.info.n_parts, 3))
            for a in range(3):
                L = []
                for s in (+1.0, -1.0):
                    q = q0.copy()
                    q[i, a] += s * h
                    plant.set_joint_coordinates(q)
                    L.append(plant.part_lengths().copy())
                r[:, a] = -(L[0] - L[1]) / (2 * h)
            out[jn] = r
    finally:
        plant.reset()
    return out
