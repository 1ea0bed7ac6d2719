"""Morris screening (SALib) of the key outputs over a Morris sweep.

The sweep spec declares ``method = "morris"`` bounds and an ``[[outputs]]`` list (base scenario
+ metric column). Every Morris point runs every base scenario; the output of a point is the
named metric of the named base's row. A trajectory in which any run failed is dropped whole for
that output (Morris elementary effects need the whole trajectory), and the table says how many
trajectories each statistic rests on.
"""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np

from neckreflex.studies.sweep import SweepSpec, design, fieldnames, read_results
from neckreflex.errors import InputError

BEGIN, END = "<!-- sensitivity:begin -->", "<!-- sensitivity:end -->"


def analyse(spec: SweepSpec, out_dir: Path, *, seed: int | None = None) -> list[dict]:
    """Morris statistics per (output, parameter) from ``out_dir/results.csv``."""
    from SALib.analyze import morris

    if spec.method != "morris":
        raise InputError(f"sweep spec {spec.source}: sensitivity needs parameters.method = \"morris\"")
    if not spec.outputs:
        raise InputError(f"sweep spec {spec.source}: declare [[outputs]] (base, metric, label)")
    rows = {r["run_id"]: r for r in read_results(Path(out_dir) / "results.csv", fieldnames(spec))}
    by = {(c["sample"], c["base"]): rows.get(c["run_id"]) for c in design(spec)[1]}
    d = spec.problem["num_vars"]
    n_pts = len(spec.points)
    n_traj = n_pts // (d + 1)
    X = np.asarray(spec.sample)
    table = []
    for o in spec.outputs:
        y = np.full(n_pts, np.nan)
        for i in range(n_pts):
            r = by.get((i, o["base"]))
            if r is not None and r["status"] == "ok" and r[o["metric"]] not in ("", "nan"):
                y[i] = float(r[o["metric"]])
        keep = [k for k in range(n_traj) if np.all(np.isfinite(y[k * (d + 1):(k + 1) * (d + 1)]))]
        base = {"output": o["label"], "base": o["base"], "metric": o["metric"], "trajectories": len(keep),
                "trajectories_planned": n_traj}
        if len(keep) < 2:
            for name in spec.names:
                table.append({**base, "parameter": name, "mu_star": math.nan, "mu": math.nan, "sigma": math.nan,
                              "mu_star_conf": math.nan})
            continue
        idx = np.concatenate([np.arange(k * (d + 1), (k + 1) * (d + 1)) for k in keep])
        res = morris.analyze(spec.problem, X[idx], y[idx], num_levels=spec.levels, seed=seed if seed is not None else spec.seed)
        for j, name in enumerate(spec.names):
            table.append({**base, "parameter": name, "mu_star": float(res["mu_star"][j]), "mu": float(res["mu"][j]),
                          "sigma": float(res["sigma"][j]), "mu_star_conf": float(res["mu_star_conf"][j])})
    return table


def write_outputs(table: list[dict], spec: SweepSpec, out_dir: Path, meta: dict) -> dict:
    """sensitivity.csv, sensitivity.md, report.html and figures/sensitivity_morris.{png,svg} in
    ``out_dir``."""
    import csv

    out_dir = Path(out_dir)
    (out_dir / "figures").mkdir(parents=True, exist_ok=True)
    with (out_dir / "sensitivity.csv").open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(table[0]))
        w.writeheader()
        for r in table:
            w.writerow(r)
    md = markdown(table, spec, meta)
    (out_dir / "sensitivity.md").write_text(md)
    figure(table, spec, out_dir / "figures" / "sensitivity_morris")
    (out_dir / "report.html").write_text(html_report(table, spec, meta))
    return {"markdown": md}


def html_report(table: list[dict], spec: SweepSpec, meta: dict) -> str:
    """The screening as one HTML page: ranges, the μ* (σ) table, the figure, provenance."""
    from html import escape

    outs = list(dict.fromkeys(r["output"] for r in table))
    head = "".join(f"<th>{escape(n.split('.', 1)[1])} μ* (σ)</th>" for n in spec.names)
    rows = []
    for o in outs:
        rs = {r["parameter"]: r for r in table if r["output"] == o}
        cells = "".join("<td>–</td>" if not math.isfinite(rs[n]["mu_star"]) else
                        f"<td>{rs[n]['mu_star']:.3g} ({rs[n]['sigma']:.3g})</td>" for n in spec.names)
        rows.append(f"<tr><td>{escape(str(o))}</td>{cells}</tr>")
    ranges = "".join(f"<li><code>{escape(n)}</code>: {lo:g} … {hi:g}</li>"
                     for n, (lo, hi) in zip(spec.names, spec.problem["bounds"]))
    return (
        "<!doctype html><html><head><meta charset='utf-8'><title>neckreflex sensitivity</title>"
        "<style>body{font-family:sans-serif;max-width:1200px;margin:2em auto}table{border-collapse:collapse}"
        "td,th{border:1px solid #ccc;padding:3px 6px;text-align:right}td:first-child{text-align:left}</style>"
        "</head><body><h1>Morris screening</h1>"
        f"<p>SALib Morris, {meta.get('trajectories', '?')} trajectories × {spec.problem['num_vars'] + 1} points, "
        f"{spec.levels} levels, seed {spec.seed}; preset <code>{escape(spec.preset)}</code>; code "
        f"{escape(str(meta.get('code_version', '?')))}. μ* = mean |elementary effect| in the output's unit "
        "for a step of Δ = levels/(2(levels−1)) of the parameter's range; σ = SD of the effects.</p>"
        f"<h2>Ranges</h2><ul>{ranges}</ul><h2>Table</h2><table><tr><th>output</th>{head}</tr>{''.join(rows)}"
        "</table><h2>Figure</h2><img src='figures/sensitivity_morris.png' style='max-width:100%'>"
        "</body></html>\n")


def markdown(table: list[dict], spec: SweepSpec, meta: dict) -> str:
    outs = list(dict.fromkeys(r["output"] for r in table))
    lines = [f"Morris screening (SALib), {meta.get('trajectories', '?')} trajectories × "
             f"{spec.problem['num_vars'] + 1} points, {spec.levels} levels, seed {spec.seed}; preset "
             f"`{spec.preset}`; code {meta.get('code_version', '?')}. μ* = mean |elementary effect| in the output's "
             "unit for a step of Δ = levels/(2(levels−1)) of the parameter's range; σ = SD of the effects "
             "(non-linearity or interaction). Ranges:", ""]
    for name, (lo, hi) in zip(spec.names, spec.problem["bounds"]):
        lines.append(f"* `{name}`: {lo:g} … {hi:g}")
    lines += ["", "| output | " + " | ".join(f"`{n.split('.', 1)[1]}` μ* (σ)" for n in spec.names) + " | trajectories |",
              "|---|" + "---|" * len(spec.names) + "---|"]
    for o in outs:
        rs = {r["parameter"]: r for r in table if r["output"] == o}
        cells = []
        for n in spec.names:
            r = rs[n]
            cells.append("–" if not math.isfinite(r["mu_star"]) else f"{r['mu_star']:.3g} ({r['sigma']:.3g})")
        first = rs[spec.names[0]]
        lines.append(f"| {o} | " + " | ".join(cells) + f" | {first['trajectories']}/{first['trajectories_planned']} |")
    lines += ["", "![Morris screening](figures/sensitivity_morris.png)", ""]
    return "\n".join(lines)


def figure(table: list[dict], spec: SweepSpec, stem: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    outs = list(dict.fromkeys(r["output"] for r in table))
    names = spec.names
    M = np.full((len(outs), len(names)), np.nan)
    for r in table:
        M[outs.index(r["output"]), names.index(r["parameter"])] = r["mu_star"]
    with np.errstate(invalid="ignore", divide="ignore"):
        rel = M / np.nanmax(np.where(np.isfinite(M), M, np.nan), axis=1, keepdims=True) if np.isfinite(M).any() else M
    fig, ax = plt.subplots(figsize=(1.3 * len(names) + 3.5, 0.55 * len(outs) + 2.0))
    im = ax.imshow(np.nan_to_num(rel, nan=0.0), cmap="viridis", vmin=0, vmax=1, aspect="auto")
    ax.set_xticks(range(len(names)), [n.split(".", 1)[1] for n in names], rotation=35, ha="right")
    ax.set_yticks(range(len(outs)), outs)
    for i in range(len(outs)):
        for j in range(len(names)):
            txt = "–" if not np.isfinite(M[i, j]) else f"{M[i, j]:.2g}"
            ax.text(j, i, txt, ha="center", va="center", fontsize=8,
                    color="white" if np.nan_to_num(rel[i, j]) < 0.6 else "black")
    fig.colorbar(im, ax=ax, label="μ* / largest μ* of the output")
    ax.set_title(f"Morris screening, preset {spec.preset} (numbers: μ* in the output's unit)")
    fig.tight_layout()
    fig.savefig(f"{stem}.png", dpi=130)
    fig.savefig(f"{stem}.svg", metadata={"Date": None})
    plt.close(fig)


def check_docs(docs_dir: Path) -> Path:
    """What :func:`update_docs` needs, checked before any run: ``docs_dir`` is a folder holding a
    regular, writable ``study.md`` with the marked section, and its ``figures`` folder can be
    written. Raises ``ValueError`` naming ``--docs``."""
    docs_dir = Path(docs_dir)
    if not docs_dir.is_dir():
        raise InputError(f"--docs {docs_dir}: " + ("is not a folder (give the documentation folder that holds study.md)"
                                                   if docs_dir.exists() else "no such folder"))
    study = docs_dir / "study.md"
    if study.is_symlink() or not study.is_file():
        raise InputError(f"--docs {docs_dir}: {study} " + ("is not a regular file" if study.exists() else "not found"))
    try:
        text = study.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"--docs {docs_dir}: {study} cannot be read ({getattr(exc, 'strerror', None) or exc})") from None
    if BEGIN not in text or END not in text:
        raise InputError(f"--docs {docs_dir}: {study} has no section marked {BEGIN} … {END}")
    fig = docs_dir / "figures"
    if (fig.exists() or fig.is_symlink()) and not fig.is_dir():
        raise InputError(f"--docs {docs_dir}: {fig} is not a folder")
    import os

    if not os.access(study, os.W_OK) or not os.access(fig if fig.is_dir() else docs_dir, os.W_OK | os.X_OK):
        raise InputError(f"--docs {docs_dir}: not writable")
    return study


def update_docs(docs_dir: Path, out_dir: Path, md: str) -> Path:
    """Copy the figure into docs_dir/figures and replace the marked section of docs_dir/study.md."""
    import shutil

    docs_dir = Path(docs_dir)
    study = docs_dir / "study.md"
    text = study.read_text()
    if BEGIN not in text or END not in text:
        raise InputError(f"{study}: no section marked {BEGIN} … {END}")
    (docs_dir / "figures").mkdir(exist_ok=True)
    for ext in ("png", "svg"):
        shutil.copyfile(Path(out_dir) / "figures" / f"sensitivity_morris.{ext}", docs_dir / "figures" / f"sensitivity_morris.{ext}")
    new = re.sub(re.escape(BEGIN) + r".*?" + re.escape(END), lambda _: f"{BEGIN}\n{md}\n{END}", text, flags=re.S)
    study.write_text(new)
    return study


__all__ = ["analyse", "write_outputs", "check_docs", "update_docs", "markdown", "figure"]
