"""Step costs as multiples of a bare MuJoCo step, all measured in one run (not a timed test).

    python benchmarks/bench_sweep.py [--runs 224] [--duration 0.5] [--workers 2] [--rounds 7] [--json out.json]

The yardstick is the **bare step**: ``mj_step`` of the package model as built (MuJoCo's
implicitfast, constant controls, no plant code; ``neckreflex.sim.batch.bare_step_s``). Against it:

* **plant step**: ``Plant.step`` (the reference: numpy Hill law, passive joints, implicit
  assembly) with constant activations, head drop gravity;
* **loop step, reference**: ``simulate`` (sim/loop.py: plant + controller + sensors + recording)
  of a head drop, per simulated step;
* **loop step, single run**: ``run_scenario`` of the same head drop on the fast path (the
  lock-step engine with B = 1, compiled kernels where numba imports), per simulated step;
* **sweep step**: ``--runs`` head drops of ``--duration`` s (KMLF, 45°, a grid over k_theta)
  through ``run_sweep`` on ``--workers`` Dask workers; each run's time in its worker (set-up,
  simulation, metrics: its ``wall_s`` row) over the steps it simulated. Its bare step is measured
  in the same workers, all at once, just before and just after each sweep round (the same load:
  two busy processes on the cores), and in this process.

The machine is shared and its speed drifts, so everything is measured in ``--rounds`` interleaved
rounds (bare, plant, loops, then a sweep round with its bare step in the workers) and each ratio
is the median over rounds of the ratio within a round.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import tempfile
import time
from pathlib import Path


def drops_spec(n: int, duration: float, offset: int = 0, batch_size: int | None = None) -> str:
    ks = ", ".join(f"{0.8 + 1.0 * (i + offset) / 997.0:.6f}" for i in range(n))
    head = f"[sweep]\nbatch_size = {batch_size}\n" if batch_size else ""
    return head + f"""
[[base]]
name = "drop"
mode = "KMLF"
direction_deg = 45.0
duration_s = {duration}
[parameters]
method = "grid"
[parameters.values]
"controller.k_theta" = [{ks}]
"""


def plant_step_s(n_steps: int = 200) -> float:
    import numpy as np

    from neckreflex.experiments.runner import get_plant

    p = get_plant(5e-4)
    p.reset()
    p.set_head_support(False)
    p.set_gravity([9.81 * 0.7071, 9.81 * 0.7071, 0.0])
    p.set_activations(np.full(188, 0.03))
    t0 = time.perf_counter()
    for _ in range(n_steps):
        p.step()
    return (time.perf_counter() - t0) / n_steps


def loop_step_s(engine: str, duration: float) -> float:
    from neckreflex.experiments.runner import run_scenario
    from neckreflex.experiments.scenario import Scenario

    scn = Scenario(name="drop", mode="KMLF", direction_deg=45.0, duration_s=duration)
    res = run_scenario(scn, engine=engine).result
    steps = round(res.duration_s / res.dt_s) + (0 if res.meta.get("support_restored") else round(res.support_s / res.dt_s))
    return res.wall_s / steps


def sweep_round(client, n: int, duration: float, offset: int, batch_size: int | None) -> dict:
    from neckreflex.sim.batch import bare_step_s
    from neckreflex.studies.sweep import parse_spec, run_sweep

    bare_w = client.run(bare_step_s)  # both workers at once: the load the sweep puts on the cores
    rows = []
    with tempfile.TemporaryDirectory() as d:
        s = run_sweep(parse_spec(drops_spec(n, duration, offset, batch_size)), Path(d) / "out", client=client,
                      on_row=rows.append)
    after = client.run(bare_step_s)  # and just after: the machine's speed drifts
    bare_w = {w: 0.5 * (bare_w[w] + after[w]) for w in bare_w}
    bad = [r for r in rows if r["status"] != "ok"]
    if bad:
        raise SystemExit(f"{len(bad)} runs failed, e.g. {bad[0]['error']}")
    steps = sum(int(r["sim_steps"]) for r in rows)
    in_runs = sum(float(r["wall_s"]) for r in rows)
    workers = len(bare_w)
    return {"bare_workers_s": statistics.median(bare_w.values()), "per_step_s": in_runs / steps,
            "wall_per_step_s": s["wall_s"] * workers / steps, "runs": len(rows), "wall_s": s["wall_s"],
            "runs_per_min": 60.0 * len(rows) / s["wall_s"], "steps": steps}


def main() -> dict:
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=224,
                    help="head drops of the sweep, in all rounds together (32 a round: full batches of 8 on 2 workers)")
    ap.add_argument("--duration", type=float, default=0.5, help="head-drop duration, s")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--rounds", type=int, default=7)  # 224 runs: 32 a round
    ap.add_argument("--batch-size", type=int, default=None, help="runs per lock-step batch (default: the engine's)")
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # as in the sweep's workers
    import mujoco

    from neckreflex.sim.batch import DEFAULT_BATCH_SIZE, bare_step_s, default_kernels, warm_up
    from neckreflex.studies.sweep import close_client, open_client

    warm_up()
    for engine in ("reference", "batch"):
        loop_step_s(engine, 0.02)
    client = open_client(args.workers)
    per_round = max(1, args.runs // args.rounds)
    rounds = []
    try:
        sweep_round(client, 2 * args.workers, 0.02, 10_000, args.batch_size)  # warm the workers
        for k in range(args.rounds):
            r = {"bare_s": bare_step_s(), "plant_s": plant_step_s(),
                 "loop_reference_s": loop_step_s("reference", args.duration),
                 "loop_single_s": loop_step_s("batch", args.duration)}
            r["bare_after_s"] = bare_step_s()
            r.update(sweep_round(client, per_round, args.duration, k * per_round, args.batch_size))
            b = 0.5 * (r["bare_s"] + r["bare_after_s"])
            r["ratios"] = {"plant": r["plant_s"] / b, "loop_reference": r["loop_reference_s"] / b,
                           "loop_single": r["loop_single_s"] / b, "sweep": r["per_step_s"] / r["bare_workers_s"],
                           "sweep_vs_bare_here": r["per_step_s"] / b,
                           "sweep_wall": r["wall_per_step_s"] / r["bare_workers_s"]}
            rounds.append(r)
    finally:
        close_client(client)

    def med(key, sub=None):
        return statistics.median((r[sub][key] if sub else r[key]) for r in rounds)

    res = {"machine": platform.processor() or platform.machine(), "cpus": os.cpu_count(), "mujoco": mujoco.__version__,
           "kernels": default_kernels(), "batch_size": args.batch_size or DEFAULT_BATCH_SIZE,
           "workers": args.workers, "runs": sum(r["runs"] for r in rounds), "duration_s": args.duration,
           "rounds": rounds}
    bare = med("bare_s")
    lines = [
        ("bare step (mj_step of the built model, implicitfast, constant controls)", bare, 1.0),
        ("plant step (Plant.step: the reference Hill law, passive joints, implicit assembly)", med("plant_s"),
         med("plant", "ratios")),
        ("loop step, reference (sim.loop.simulate: plant + controller + sensors + recording)",
         med("loop_reference_s"), med("loop_reference", "ratios")),
        ("loop step, single run (run_scenario: the batch engine with B = 1)", med("loop_single_s"),
         med("loop_single", "ratios")),
        (f"sweep step ({args.workers} Dask workers, {res['runs']} head drops of {args.duration:g} s, per step in "
         "its worker)", med("per_step_s"), med("sweep", "ratios")),
    ]
    print(f"{res['machine']}, {res['cpus']} CPUs, MuJoCo {res['mujoco']}, kernels {res['kernels']}, "
          f"batch size {res['batch_size']}; medians of {args.rounds} interleaved rounds")
    for name, s, ratio in lines:
        print(f"  {name:104s} {s * 1e6:7.1f} us  {ratio:5.2f} x bare")
    print(f"  (sweep: bare step in the busy workers {med('bare_workers_s') * 1e6:.1f} us; the sweep step is "
          f"{med('sweep_vs_bare_here', 'ratios'):.2f} x the bare step of this process, and "
          f"{med('sweep_wall', 'ratios'):.2f} x from the sweep's wall time (Dask and the client included); "
          f"{med('runs_per_min'):.0f} runs/min)")
    res["summary"] = {"bare_step_us": bare * 1e6, "plant_over_bare": med("plant", "ratios"),
                      "loop_reference_over_bare": med("loop_reference", "ratios"),
                      "loop_single_over_bare": med("loop_single", "ratios"), "sweep_over_bare": med("sweep", "ratios"),
                      "sweep_over_bare_here": med("sweep_vs_bare_here", "ratios"),
                      "sweep_wall_over_bare": med("sweep_wall", "ratios"), "runs_per_min": med("runs_per_min")}
    if args.json:
        Path(args.json).write_text(json.dumps(res, indent=2) + "\n")
    return res


if __name__ == "__main__":
    main()
