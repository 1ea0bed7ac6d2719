"""Stability evidence on the revised plant (SPEC §2.2/2.4/3.3/4.2 revised): small sweeps, one figure.

Every upright run starts from HYOID's neutral posture with gravity on at t = 0 (SPEC §4.2) and
gets the robustness pulse of SPEC §4.2 (0.1 g, 100 ms half-sine T1 pulse at 0.5 s, head thrown
forward; the packaged ``upright_pulse_0p1g_0p5s.csv``), 2 s, judged by the SPEC §4.2 rule (head
CG range over the last 0.5 s < 2 mm, within 15 mm and 5 deg of neutral at the end).

1. Upright KF (the pulse would arm MLF, which KF does not use) over k_thetadot x intervertebral
   damping (HYOID's per-level damping x 0.5, 1, 2, and the uniform 1.5 N m s/rad option).
2. Upright KMLF (MLF armed by the pulse), HYOID's damping, over k_thetadot x k_L (k_theta and
   k_Ldot as printed).
3. Head drop 0 deg, KMLF, reference gains: the first forward peak of x' (t <= 150 ms) and the
   largest backward x' (a rebound past the start), over the damping variants of 1 and the muscle
   damping range.
Plus single diagnostic runs (``DIAGNOSTICS``): the tone pattern following alpha (the earlier
rule) vs fixed at onset, with and without the pulse.

Single process, a few minutes on one core. Writes docs/figures/stability_evidence.png/.svg and
docs/figures/stability_evidence.json (the numbers).

    python tools/stability_evidence.py [out_dir]
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np

from neckreflex.experiments.runner import run_scenario
from neckreflex.experiments.scenario import Scenario
from neckreflex.experiments.study import upright_stability
from neckreflex.model.plant import INTERVERTEBRAL_DAMPING_NMS_PER_RAD as C_IV, MUSCLE_DAMPING_DEFAULT
from neckreflex.sim.loading import robustness_pulse_path

KTHD = (0.0, 0.1, 0.2, 0.3, 0.47, 0.7)
KL = (5.0, 10.0, 25.0, 75.0, 150.0, 500.0)
#: intervertebral damping variants: (label, plant options)
DAMPING = (("HYOID ×0.5", {"intervertebral_damping_scale": 0.5}),
           ("HYOID (shipped)", {}),
           ("HYOID ×2", {"intervertebral_damping_scale": 2.0}),
           (f"uniform {C_IV:g}", {"intervertebral_damping": "uniform"}))
MUSCLE_D = (0.01, MUSCLE_DAMPING_DEFAULT, 0.1)


def _upright(mode: str, controller: dict, plant: dict, pulse: str | None) -> dict:
    scn = Scenario(name="u", mode=mode, posture="upright", duration_s=2.0, pulse_file=pulse,
                   plant=plant, controller=controller)
    try:
        out = run_scenario(scn)
        rule = upright_stability(out.kinematics)
        rule["alpha_flips"] = int(np.sum(np.abs(np.diff(out.kinematics["alpha_deg"])) > 90.0))
    except Exception as exc:  # a diverged run is unstable
        rule = {"stable": False, "late_range_mm": float("inf"), "error": str(exc).splitlines()[0]}
    return rule


def upright_kf_grid(pulse: str) -> list[dict]:
    rows = []
    for label, plant in DAMPING:
        for k in KTHD:
            rule = _upright("KF", {"k_thetadot_s": k}, plant, pulse)
            rows.append({"damping": label, "k_thetadot_s": k, **rule})
            print(f"KF {label} kthd={k}: stable={rule['stable']} late range {rule['late_range_mm']:.2f} mm", flush=True)
    return rows


def upright_kmlf_grid(pulse: str) -> list[dict]:
    rows = []
    for kl in KL:
        for k in KTHD:
            rule = _upright("KMLF", {"k_thetadot_s": k, "k_L_per_m": kl}, {}, pulse)
            rows.append({"k_L_per_m": kl, "k_thetadot_s": k, **rule})
            print(f"KMLF k_L={kl} kthd={k}: stable={rule['stable']} late range {rule['late_range_mm']:.2f} mm", flush=True)
    return rows


#: single upright runs (shipped plant) that separate the causes
DIAGNOSTICS = (
    ("KMLF reference gains, no pulse (the SPEC 4.2 run)", "KMLF", {}, False),
    ("KMLF reference gains, tone pattern following alpha (earlier rule), no pulse", "KMLF", {"tone_pattern": "follow"}, False),
    ("tone only (k_theta = k_thetadot = 0), pulse", "KF", {"k_theta": 0.0, "k_thetadot_s": 0.0}, True),
    ("tone only, tone pattern following alpha (earlier rule), pulse", "KF",
     {"k_theta": 0.0, "k_thetadot_s": 0.0, "tone_pattern": "follow"}, True),
    ("KF reference gains, pulse", "KF", {}, True),
    ("KMLF reference gains, pulse (MLF armed by it)", "KMLF", {}, True),
)


def diagnostics(pulse: str) -> list[dict]:
    rows = []
    for name, mode, ctl, with_pulse in DIAGNOSTICS:
        rule = _upright(mode, ctl, {}, pulse if with_pulse else None)
        rows.append({"case": name, "mode": mode, "controller": ctl, "pulse": with_pulse, **rule})
        print(rows[-1], flush=True)
    return rows


def rebound_grid() -> list[dict]:
    rows = []
    for d in MUSCLE_D:
        for label, plant in DAMPING:
            out = run_scenario(Scenario(name="h", mode="KMLF", direction_deg=0.0, duration_s=0.4,
                                        plant={**plant, "muscle_damping_coefficient": d}))
            xp = out.kinematics["head_dxp_mm"]
            first = out.kinematics["time_s"] <= 0.15  # the first forward excursion, before any rebound
            rows.append({"damping": label, "muscle_d": d, "forward_peak_mm": float(xp[first].max()),
                         "rebound_mm": float(xp.min()),
                         "rebound_time_ms": float(out.kinematics["time_s"][int(np.argmin(xp))] * 1e3)})
            print(rows[-1], flush=True)
    return rows


def _grid_panel(ax, rows, ykey, yvals, ylabels, title):
    R = np.array([[next(r for r in rows if r[ykey] == y and r["k_thetadot_s"] == k)["late_range_mm"]
                   for k in KTHD] for y in yvals])
    S = np.array([[next(r for r in rows if r[ykey] == y and r["k_thetadot_s"] == k)["stable"]
                   for k in KTHD] for y in yvals])
    im = ax.imshow(np.log10(np.clip(R, 1e-2, 1e3)), origin="lower", cmap="viridis", aspect="auto", vmin=-1, vmax=2.5)
    for i in range(len(yvals)):
        for j in range(len(KTHD)):
            ax.text(j, i, ("✓ " if S[i, j] else "✗ ") + (f"{R[i, j]:.1f}" if np.isfinite(R[i, j]) else "div"),
                    ha="center", va="center", fontsize=7, color="w" if R[i, j] < 10 else "k")
    ax.set_xticks(range(len(KTHD)), [f"{k:g}" for k in KTHD])
    ax.set_yticks(range(len(yvals)), ylabels)
    ax.set_xlabel("k_θ̇ (s/rad); reference 0.47")
    ax.set_title(title, fontsize=9)
    return im


def plot(kf, kmlf, hd, out_dir: Path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    labels = [lab for lab, _ in DAMPING]
    fig, (a0, a1, a2) = plt.subplots(1, 3, figsize=(17, 4.6), constrained_layout=True)
    _grid_panel(a0, kf, "damping", labels, labels,
                "Upright KF from neutral, 0.1 g pulse at 0.5 s: head CG range\n"
                "over the last 0.5 s (mm); ✓ = settled by SPEC §4.2")
    a0.set_ylabel("intervertebral damping")
    im = _grid_panel(a1, kmlf, "k_L_per_m", KL, [f"{k:g}" for k in KL],
                     "Upright KMLF from neutral, same pulse (arms MLF), HYOID damping:\n"
                     "head CG range over the last 0.5 s (mm); ✓ = settled")
    a1.set_ylabel("k_L (1/m); reference 500")
    fig.colorbar(im, ax=a1, label="log10 range (mm)")
    x = np.arange(len(DAMPING))
    for d, m in zip(MUSCLE_D, "os^"):
        rows = [next(r for r in hd if r["damping"] == lab and r["muscle_d"] == d) for lab in labels]
        a2.plot(x, [r["forward_peak_mm"] for r in rows], m + "-", label=f"first forward peak (≤150 ms), muscle d = {d:g}")
        a2.plot(x, [r["rebound_mm"] for r in rows], m + "--", label=f"most backward x′, muscle d = {d:g}")
    a2.axhline(0, color="0.6", lw=0.5)
    a2.set_xticks(x, labels, fontsize=8)
    a2.set_xlabel("intervertebral damping")
    a2.set_ylabel("head CG x′ (mm)")
    a2.set_title("Head drop 0°, KMLF, reference gains:\nfirst forward peak and most backward x′ (0–400 ms)", fontsize=9)
    a2.legend(fontsize=7)
    out_dir.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_dir / "stability_evidence.png", dpi=130, metadata={"Software": None})
    with matplotlib.rc_context({"svg.hashsalt": "neckreflex"}):
        fig.savefig(out_dir / "stability_evidence.svg", metadata={"Date": None})
    plt.close(fig)


def main(out_dir: str = "docs/figures") -> None:
    t0 = time.perf_counter()
    pulse = robustness_pulse_path()
    kf = upright_kf_grid(pulse)
    kmlf = upright_kmlf_grid(pulse)
    diag = diagnostics(pulse)
    hd = rebound_grid()
    out = Path(out_dir)
    plot(kf, kmlf, hd, out)
    (out / "stability_evidence.json").write_text(json.dumps(
        {"plant": "revised (HYOID forces, HYOID per-level damping, tone fixed at onset, upright from neutral)",
         "pulse": "0.1 g, 100 ms half-sine T1 pulse at 0.5 s (packaged upright_pulse_0p1g_0p5s.csv)",
         "upright_KF": kf, "upright_KMLF": kmlf, "diagnostics_upright": diag, "headdrop_0deg_KMLF": hd,
         "wall_s": time.perf_counter() - t0}, indent=1, default=str) + "\n")
    print(f"wrote {out}/stability_evidence.png/.svg/.json in {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main(*sys.argv[1:2])
