"""Isometric strength experiment (SPEC §4.4): the model's moments beside volunteer data."""

from __future__ import annotations

import numpy as np

#: (table label, JSON key, volunteer key, exertion in strength()["exertions"], moment-arm axis)
ROWS = (("flexion", "flexion_Nm", "flexion", "flexion", "fe"),
        ("extension", "extension_Nm", "extension", "extension", "fe"),
        ("right lateral bending", "lateral_bending_Nm", "lateral_bending", "lateral_bending_right", "lb"),
        ("right axial rotation", "axial_rotation_Nm", "axial_rotation", "axial_rotation_right", "ar"),
        ("synergy flexion (a = w(α=0°))", "synergy_flexion_Nm", "flexion", None, None),
        ("synergy extension (a = w(α=180°))", "synergy_extension_Nm", "extension", None, None))


def strength_summary(plant=None, tuning=None) -> dict:
    """Full strength result of :func:`neckreflex.model.strength.strength` (N m)."""
    from neckreflex.model.strength import strength

    if plant is None:
        from neckreflex.experiments.runner import get_plant

        plant = get_plant(5e-4)
    return strength(plant, tuning)


def _arm_mm(s: dict, muscle: str, axis: str) -> tuple[float, float | None]:
    """Mean |r| (mm) about ``axis`` at C7–T1 of the muscle's right parts, model and HYOID."""
    parts = [v["C7_T1"] for k, v in s["moment_arms_neutral"]["parts"].items()
             if k.rsplit("_", 2)[0] == muscle]
    model = float(np.mean([abs(p["model_m"][axis]) for p in parts])) * 1e3
    hy = [abs(p["hyoid_m"][axis]) for p in parts if "hyoid_m" in p]
    return model, (float(np.mean(hy)) * 1e3 if hy else None)


def strength_table(s: dict, n_top: int = 4) -> list[dict]:
    """Rows: exertion, the whole-neck and the spine-locked model moments, each volunteer study's
    mean ± SD (N m), and the muscles with the largest whole-neck shares (with their mean C7–T1
    moment arm about the exertion axis, model / HYOID)."""
    rows = []
    vol = s["volunteers_male_Nm_mean_sd"]
    wn = s.get("whole_neck")
    for label, key, vkey, ex, axis in ROWS:
        row = {"exertion": label}
        if wn is not None:
            row["whole_neck_Nm"] = float(wn[key])
        row["spine_locked_Nm"] = float(s[key])
        synergy = ex is None  # not a maximal exertion: no volunteer counterpart
        for study, d in vol.items():
            row[study] = f"{d[vkey][0]} ± {d[vkey][1]}" if vkey in d and not synergy else "–"
        within = (wn or s).get("within_vasavada_2001_1sd", {}).get(vkey)
        row["within Vasavada 2001 ± 1 SD" + (" (whole neck)" if wn else "")] = (
            "–" if synergy or within is None else ("yes" if within else "no"))
        if synergy:
            row["largest shares (r at C7–T1 model/HYOID mm)"] = "–"
        else:
            cells = []
            for mus, d in list((wn or s)["exertions"][ex]["by_muscle"].items())[:n_top]:
                m, h = _arm_mm(s, mus, axis)
                cells.append(f"{mus} {d['share']:.0%} ({m:.0f}/{'–' if h is None else f'{h:.0f}'})")
            row["largest shares (r at C7–T1 model/HYOID mm)"] = "; ".join(cells)
        rows.append(row)
    return rows
