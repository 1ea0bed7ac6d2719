"""CLI commands about the head–neck model: ``neckreflex model info`` and ``neckreflex strength``."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import typer
from rich.console import Console
from rich.table import Table

from neckreflex.cli.errors import EXIT_CODES_HELP, guarded, route_mujoco_warnings
from neckreflex.experiments.output import check_json_file, write_json_file

model_app = typer.Typer(help="Inspect the head-neck model.", no_args_is_help=True,
                        add_completion=False, rich_markup_mode=None, pretty_exceptions_enable=False)


@model_app.command("info", epilog=EXIT_CODES_HELP)
@guarded
def info() -> None:
    """Bodies, degrees of freedom, parts per muscle and total F_max per side."""
    from neckreflex.model.plant import Plant

    route_mujoco_warnings()
    con = Console()
    p = Plant()
    m = p.model
    tb = Table(title=f"Bodies (compile {p.info.compile_s * 1e3:.1f} ms, dt {p.dt * 1e3:.2f} ms)")
    for c in ("body", "mass kg", "I1 kg m²", "I2", "I3 (principal)", "hinges"):
        tb.add_column(c)
    for name in p.body_names:
        bid = p.info.body_id[name]
        I = m.body_inertia[bid]
        tb.add_row(name, f"{m.body_mass[bid]:.3f}", *(f"{x:.2e}" for x in I),
                   str(m.body_jntnum[bid]))
    con.print(tb)
    con.print(f"DOF: {m.nv} hinges ({len(p.info.levels)} levels x 3: flexion-extension, "
              f"lateral bending, axial rotation); parts: {p.info.n_parts}; "
              f"elements (tendons/actuators): {p.info.n_elements}")
    parts = p.parts
    fmax = np.zeros(parts.n_parts)
    fmax[p.info.elem_part] = p.elem_fmax
    tm = Table(title="Muscles (per side)")
    for c in ("muscle", "parts", "elements", "F_max L (N)", "F_max R (N)", "group"):
        tm.add_column(c)
    counts = np.bincount(p.info.elem_part, minlength=parts.n_parts)
    for e in parts.muscles:
        jl, jr = parts.parts_of_muscle(e.muscle, "L"), parts.parts_of_muscle(e.muscle, "R")
        tm.add_row(e.muscle, str(len(jl)), str(int(counts[jl].sum())), f"{fmax[jl].sum():.1f}",
                   f"{fmax[jr].sum():.1f}", e.tuning_group)
    left, right = fmax[parts.side == 0].sum(), fmax[parts.side == 1].sum()
    tm.add_row("total", str(parts.n_per_side), "", f"{left:.1f}", f"{right:.1f}", "")
    con.print(tm)


@guarded
def strength(
    json_out: Path | None = typer.Option(None, "--json", help="Write the result as JSON (its folder is created if missing). An existing file is replaced only if neckreflex wrote it, or with --force."),
    force: bool = typer.Option(False, "--force", help="Replace an existing --json file that neckreflex did not write."),
) -> None:
    """Isometric neck strength at C7-T1 beside volunteer data (SPEC §4.4)."""
    from neckreflex.model.strength import VOLUNTEERS
    from neckreflex.model.strength import strength as compute

    if json_out is not None:
        check_json_file(json_out, force=force)  # before the computation
    route_mujoco_warnings()
    r = compute()
    wn = r["whole_neck"]
    con = Console()
    t = Table(title="Isometric strength at C7-T1 (N m), model vs male volunteers (mean ± SD)")
    t.add_column("exertion")
    t.add_column("whole neck")
    t.add_column("spine locked")
    for v in VOLUNTEERS:
        t.add_column(v)
    rows = (("flexion", "flexion", "flexion_Nm"), ("extension", "extension", "extension_Nm"),
            ("lateral bending (R)", "lateral_bending", "lateral_bending_Nm"),
            ("axial rotation (R)", "axial_rotation", "axial_rotation_Nm"))
    for label, key, k in rows:
        cells = []
        for v in VOLUNTEERS.values():
            cells.append(f"{v[key][0]} ± {v[key][1]}" if key in v else "–")
        t.add_row(label, f"{wn[k]:.1f}", f"{r[k]:.1f}", *cells)
    con.print(t)
    con.print("whole neck (SPEC 4.4 b, compared with volunteers): every joint in equilibrium, force at the "
              f"{wn['force_point'].replace('_', ' ')}; spine locked: the reference's protocol (4.4 a)")
    for ex, e in wn["exertions"].items():
        if not ex.endswith("_left"):
            top = ", ".join(f"{k} {v['share']:.0%}" for k, v in list(e["by_muscle"].items())[:4])
            con.print(f"whole neck {ex}: {e['moment_Nm']:.1f} N m; largest shares: {top}")
    con.print("whole neck within Vasavada 2001 mean ± 1 SD: " + ", ".join(
        f"{k} {'yes' if v else 'no'} ({wn['vasavada_2001_z'][k]:+.2f} SD)" for k, v in wn["within_vasavada_2001_1sd"].items()))
    sens = wn["point_sensitivity"]
    con.print(f"force point ±{sens['shift_m'] * 100:g} cm (flexion / extension / lateral bending N m): " + "; ".join(
        f"{lab} {sens[f'point_{lab}']['flexion_Nm']:.1f} / {sens[f'point_{lab}']['extension_Nm']:.1f} / "
        f"{sens[f'point_{lab}']['lateral_bending_Nm']:.1f}" for lab in ("up", "down", "anterior", "posterior")))
    con.print(f"synergy (reconstructed tuning table): a = w(0°) flexion {r['synergy_flexion_Nm']:.1f} N m; "
              f"a = w(180°) extension {r['synergy_extension_Nm']:.1f} N m "
              f"(ratio {r['synergy_flexion_Nm'] / r['synergy_extension_Nm']:.2f})")
    if json_out is not None:
        write_json_file(json_out, r, command="strength", force=force)
        con.print(f"wrote {json_out}")
