"""The benchmark harness of ``lap-planner bench`` (``scripts/bench.sh``): each case of a suite
in a fresh process (its peak memory its own), the online planner in a real race, the plant's
speed; JSON and markdown tables in the output folder, optionally the README's tables.

Suites: ``problem2`` and ``algorithm1`` (wall time split into track, build, solver, other),
``nlp`` (Problem 1 after Algorithm 1), ``plant``, ``online``, ``stint`` and ``frontier``
(the race strategy issue's: ten Le Mans laps at 30 m, and ten budgets per lap from 30 to 50
MJ at 30 m, each as the command runs them, whole-process wall time).
"""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from lap_planner.options import out_dir, resolve_config, say



def run_case(args) -> int:
    """One benchmark case in a fresh process (so its peak memory is its own)."""
    import resource

    from lap_planner.core.grid import GRIDS
    from lap_planner.core.track import load_track

    cfg = resolve_config(args)
    runs = []
    for _ in range(args.repeat):
        t0 = time.perf_counter()
        fine = load_track(cfg.track.name, cfg.track.ds_m, cfg.track.curvature_smoothing_m)
        t_track = time.perf_counter() - t0
        gridded = GRIDS[args.grid].solve(fine, cfg, args.thermal)
        track, result = gridded.track, gridded.result
        wall = time.perf_counter() - t0
        h = result.history
        first, p3 = h[0], h[1:]
        build = sum(x.build_time_s for x in h)
        solver = sum(x.solver_time_s for x in h)
        runs.append({
            "wall_s": wall, "track_s": t_track, "build_s": build, "solver_s": solver,
            "other_s": wall - t_track - build - solver,
            "problem2_s": first.solve_time_s, "problem2_solver_s": first.solver_time_s,
            "problem2_iterations": first.solver_iterations,
            "first_build_s": first.build_time_s + (p3[0].build_time_s if p3 else 0.0),
            "update_per_iteration_s": float(np.mean([x.build_time_s for x in p3])) if p3
            else None,
            "solver_per_iteration_s": float(np.mean([x.solver_time_s for x in p3])) if p3
            else None,
            "outer_iterations": len(p3), "converged": result.converged,
            "ipm_iterations": [x.solver_iterations for x in h],
            "lap_time_s": result.solution.lap_time_s, "grid": args.grid,
            "nodes_per_round": list(gridded.nodes_per_round)})
        if args.nlp:
            from lap_planner.core.scp import refine_with_nlp
            r = refine_with_nlp(track, cfg, result).nlp
            runs[-1].update(nlp_status=r.status, nlp_return_status=r.return_status,
                            nlp_iterations=r.iterations, nlp_setup_s=r.setup_time_s,
                            nlp_solve_s=r.solve_time_s, nlp_lap_time_s=r.lap_time_s,
                            nlp_max_dv_mps=r.max_dv_mps, nlp_max_violation=r.max_violation)
    best = min(runs, key=lambda r: r["wall_s"])
    best = dict(best, wall_median_s=statistics.median(r["wall_s"] for r in runs),
                n_points=track.n_points, ds_m=float(track.cell_m.min()),
                transmission=cfg.transmission.type,
                thermal=args.thermal.name, energy_budget_J=cfg.battery.energy_budget_J,
                peak_rss_MB=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0)
    print(json.dumps(best))
    return 0


SUITES = {
    # name -> list of (transmission, thermal, ds, energy_MJ or None, grid) ; repeat count
    "problem2": ([(t, "off", ds, None, "uniform") for t in ("fgt", "cvt")
                  for ds in (40.0, 20.0, 10.0, 5.0)], 3),
    "algorithm1": ([(t, m, 10.0, None, "uniform") for t in ("fgt", "cvt")
                    for m in ("cold-start", "long-run")]
                   + [("fgt", "long-run", ds, None, "uniform") for ds in (40.0, 20.0, 5.0)]
                   + [("fgt", m, 10.0, None, "adaptive") for m in ("cold-start", "long-run")],
                   1),
    "nlp": ([(t, m, 10.0, e, "uniform") for t in ("fgt", "cvt")
             for m in ("cold-start", "long-run") for e in (50.0, 30.0)], 1),
}


def _bench_table(cases: list[dict]) -> str:
    def num(x, fmt):
        return "-" if x is None else format(x, fmt)
    lines = ["| transmission | thermal | grid | ds [m] | N | wall [s] | build | solver | other | "
             "Problem 2 [s] | first build | update/it | solver/it | Problem 3 solves | "
             "IPM iterations | peak RSS [MB] | lap [s] |",
             "|" + "---|" * 17]
    for c in cases:
        grid = c["grid"]
        if grid != "uniform":       # the nodes of each round; timings are the last round's
            grid += " (" + "/".join(map(str, c["nodes_per_round"])) + ")"
        lines.append(
            f"| {c['transmission'].upper()} | {c['thermal']} | {grid} | {c['ds_m']:.0f} | "
            f"{c['n_points']} | {c['wall_s']:.2f} | {c['build_s']:.3f} | {c['solver_s']:.3f} | "
            f"{c['other_s'] + c['track_s']:.3f} | {c['problem2_s']:.3f} | "
            f"{c['first_build_s']:.3f} | {num(c['update_per_iteration_s'], '.3f')} | "
            f"{num(c['solver_per_iteration_s'], '.3f')} | {c['outer_iterations']} | "
            f"{'/'.join(map(str, c['ipm_iterations']))} | {c['peak_rss_MB']:.0f} | "
            f"{c['lap_time_s']:.3f} |")
    return "\n".join(lines) + "\n"


def _nlp_table(cases: list[dict]) -> str:
    lines = ["| transmission | thermal | energy [MJ] | Algorithm 1 [s] | Problem 3 solves | "
             "NLP setup [s] | NLP solve [s] | IPOPT iterations | status | lap Alg. 1 [s] | "
             "lap NLP [s] | NLP - Alg. 1 | max dv [m/s] | violation |",
             "|" + "---|" * 14]
    for c in cases:
        gain = c["nlp_lap_time_s"] - c["lap_time_s"]
        lines.append(
            f"| {c['transmission'].upper()} | {c['thermal']} | "
            f"{c['energy_budget_J'] / 1e6:.0f} | {c['wall_s']:.2f} | {c['outer_iterations']} | "
            f"{c['nlp_setup_s']:.2f} | {c['nlp_solve_s']:.2f} | {c['nlp_iterations']} | "
            f"{c['nlp_return_status']} | {c['lap_time_s']:.3f} | {c['nlp_lap_time_s']:.3f} | "
            f"{gain:+.4f} s ({gain / c['lap_time_s'] * 100:+.4f} %) | "
            f"{c['nlp_max_dv_mps']:.3f} | {c['nlp_max_violation']:.1e} |")
    return "\n".join(lines) + "\n"


class cpu_load:
    """``n`` CPU-bound processes for the duration of a benchmark (to measure rates under
    load); each also exits by itself within a second of this process's death."""

    BURN = ("import os, time\nparent = os.getppid()\nwhile os.getppid() == parent:\n"
            "    end = time.monotonic() + 0.5\n    while time.monotonic() < end:\n        pass\n")

    def __init__(self, n: int):
        self.n, self.procs = n, []

    def __enter__(self):
        self.procs = [subprocess.Popen([sys.executable, "-c", self.BURN]) for _ in range(self.n)]
        return self

    def __exit__(self, *exc):
        for p in self.procs:
            p.kill()
            p.wait()


def _bench_online(args, out: Path) -> None:
    """The online planner in a real race (simulator, planner, recorder processes): replan
    latency with a full-lap horizon, setpoint rate while replans run, end-to-end latency."""
    from lap_planner.ros.race import run_race
    from lap_planner.core.params import with_overrides
    cfg = with_overrides(resolve_config(args), {"simulator.real_time_factor":
                                                 args.real_time_factor},
                         source="--real-time-factor")
    laps = args.laps or 1
    with cpu_load(args.load):
        summary = run_race(cfg, laps, out / "online_race", say=say)
    m = dict(summary["online"])
    m.update(track=cfg.track.name, laps=[lap["lap_time_s"] for lap in summary["laps"]],
             planner_ds_m=cfg.planner.ds_m, replan_iterations=cfg.planner.replan_iterations,
             real_time_factor=cfg.simulator.real_time_factor, cpus=os.cpu_count(),
             background_load=args.load)
    (out / "online.json").write_text(json.dumps({"suite": "online", **m}, indent=2))
    lat, e2e = m["replan_latency_s"], m["end_to_end_latency_s"]
    table = (
        "| track | real-time factor | busy processes beside | grid [m] | horizon | replans | "
        "replan p50 / p95 / max [s] | setpoints [Hz] | setpoints during replans [Hz] | "
        "end-to-end p50 / p95 / max [ms] | laps [s] |\n"
        "|---|---|---|---|---|---|---|---|---|---|---|\n"
        f"| {m['track']} | {m['real_time_factor']:g} | {args.load} | {m['planner_ds_m']:g} | "
        f"one lap | {m['replans']} | "
        f"{lat['p50']:.2f} / {lat['p95']:.2f} / {lat['max']:.2f} | "
        f"{m['setpoint_rate_hz']:.1f} | {m['setpoint_rate_during_replans_hz']:.1f} | "
        f"{e2e['p50'] * 1e3:.1f} / {e2e['p95'] * 1e3:.1f} / {e2e['max'] * 1e3:.1f} | "
        + ", ".join(f"{t:.2f}" for t in m["laps"]) + " |\n")
    _publish(args, out, "online", table)


def _bench_plant(args, out: Path) -> None:
    """Plant simulation speed: simulated seconds per wall second at 10 ms and 1 ms steps,
    driving the long-run plan of the default track."""
    from lap_planner.core.plant import Plant
    from lap_planner.core.scp import solve_lap
    from lap_planner.core.track import load_track
    cfg = resolve_config(args)
    track = load_track(cfg.track.name, cfg.track.ds_m, cfg.track.curvature_smoothing_m)
    lap = solve_lap(track, cfg, "long-run")
    p = lap.solution.profile
    rows = []
    for dt in (0.01, 0.001):
        say(f"bench plant: dt = {dt * 1e3:g} ms ...")
        t0 = time.perf_counter()
        run = Plant(cfg).drive(track, p.v_max_mps, p.s_m, p.F_m_N, p.gamma, p.v_mps, dt,
                               lap.temperatures_degC[:, 0], cfg.battery.energy_budget_J)
        wall = time.perf_counter() - t0
        rows.append({"dt_s": dt, "simulated_s": run.lap_time_s, "wall_s": wall,
                     "realtime_factor": run.lap_time_s / wall, "steps": int(run.t_s.size)})
    (out / "plant.json").write_text(json.dumps({"suite": "plant", "cases": rows}, indent=2))
    table = ("| step | simulated [s] | wall [s] | simulated s per wall s | steps |\n"
             "|---|---|---|---|---|\n" + "".join(
                 f"| {r['dt_s'] * 1e3:g} ms | {r['simulated_s']:.1f} | {r['wall_s']:.2f} | "
                 f"{r['realtime_factor']:.1f} | {r['steps']} |\n" for r in rows))
    _publish(args, out, "plant", table)


STINT_LAPS, STINT_DS_M = 10, 30.0


def _timed_command(args, words: list[str]) -> float:
    """``lap-planner WORDS`` (with the bench's ``--config`` and ``--track``) in a fresh
    process: its wall time [s]; its exit status if it fails."""
    cmd = [sys.executable, "-m", "lap_planner", *words]
    if args.config:
        cmd += ["--config", args.config]
    if args.track:
        cmd += ["--track", args.track]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        sys.stderr.write(proc.stderr)
        raise SystemExit(proc.returncode)
    return wall


def _bench_stint(args, out: Path) -> None:
    """A stint from a cold start on the default track at 30 m: the stacked solve (the stint's
    optimum) against the laps planned one at a time (the planner's rule), whole-process wall
    time of each, run in turn."""
    laps = args.laps or STINT_LAPS
    rows = []
    for method in ("stacked", "independent"):
        say(f"bench stint: {laps} laps, {method} ...")
        d = out / f"stint_{method}"
        wall = _timed_command(args, ["stint", "--laps", str(laps), "--out", str(d), "--ds-m",
                                     str(args.ds[0] if args.ds else STINT_DS_M),
                                     "--method", method])
        data = json.loads((d / "summary.json").read_text())
        rows.append({"method": method, "total_time_s": data["total_time_s"],
                     "laps_s": [x["lap_time_s"] for x in data["laps"]],
                     "energy_MJ": [x["energy_used_J"] / 1e6 for x in data["laps"]],
                     "solve_time_s": data["solve_time_s"], "process_wall_s": wall,
                     "solves": len(data["history"]), "nodes": data["track"]["n_points"] * laps,
                     "track": data["track"]["name"], "converged": data["converged"]})
    best = rows[0]["total_time_s"]
    (out / "stint.json").write_text(json.dumps({"suite": "stint", "cases": rows}, indent=2))
    table = ("| track | laps | method | grid nodes | stint [s] | against stacked | Problem 2/3 "
             "solves | solve [s] | process wall [s] | first / last lap [s] |\n"
             "|---|---|---|---|---|---|---|---|---|---|\n" + "".join(
                 f"| {r['track']} | {laps} | {r['method']} | {r['nodes']} | "
                 f"{r['total_time_s']:.2f} | {100 * (r['total_time_s'] / best - 1):+.2f} % | "
                 f"{r['solves']} | {r['solve_time_s']:.1f} | {r['process_wall_s']:.1f} | "
                 f"{r['laps_s'][0]:.2f} / {r['laps_s'][-1]:.2f} |\n" for r in rows))
    _publish(args, out, "stint", table)


FRONTIER_SPAN, FRONTIER_DS_M = "30:50:10", 30.0


def _bench_frontier(args, out: Path) -> None:
    """``lap-planner frontier --thermal long-run`` on the default track at 30 m, ten budgets
    per lap from 30 to 50 MJ, ``--repeat`` runs (default 3) each in a fresh process: its
    whole-process wall time (imports and the plot included) and peak memory."""
    import resource

    ds = args.ds[0] if args.ds else FRONTIER_DS_M
    runs, points = [], []
    for k in range(args.repeat or 3):
        say(f"bench frontier: run {k + 1}, {FRONTIER_SPAN} MJ at {ds:g} m ...")
        d = out / "frontier_run"
        runs.append(_timed_command(args, ["frontier", "--out", str(d), "--thermal", "long-run",
                                          "--ds-m", str(ds), "--energy-mj", FRONTIER_SPAN]))
        lines = (d / "frontier.csv").read_text().splitlines()
        head = lines[0].split(",")
        points = [dict(zip(head, line.split(","))) for line in lines[1:]]
    peak_mb = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
    ok = [p for p in points if p["status"] == "ok"]
    row = {"track": args.track or resolve_config(args).track.name, "ds_m": ds,
           "points": len(points), "solved": len(ok),
           "carried": sum(p["source"] == "carried" for p in ok),
           "ipopt_iterations": sum(int(p["iterations"]) for p in ok),
           "wall_s": runs, "median_wall_s": statistics.median(runs), "peak_rss_MB": peak_mb,
           "lap_time_s": {p["energy_budget_J"]: float(p["lap_time_s"]) for p in ok}}
    (out / "frontier.json").write_text(json.dumps({"suite": "frontier", "cases": [row]},
                                                  indent=2))
    laps = list(row["lap_time_s"].values())
    table = ("| track | grid [m] | budgets | solved (carried) | IPOPT iterations | process wall "
             "[s], median (runs) | peak RSS [MB] | lap at the least / most energy [s] |\n"
             "|---|---|---|---|---|---|---|---|\n"
             f"| {row['track']} | {ds:g} | {row['points']} ({FRONTIER_SPAN} MJ) | "
             f"{row['solved']} ({row['carried']}) | {row['ipopt_iterations']} | "
             f"{row['median_wall_s']:.1f} ({', '.join(f'{w:.1f}' for w in runs)}) | "
             f"{peak_mb:.0f} | {laps[0]:.3f} / {laps[-1]:.3f} |\n")
    _publish(args, out, "frontier", table)


def _publish(args, out: Path, suite: str, table: str) -> None:
    """A suite's table: ``out/SUITE.md``, stdout, and the README's ``bench-SUITE`` table
    with ``--readme``."""
    (out / f"{suite}.md").write_text(table)
    print(f"{suite}:\n{table}")
    if args.readme:
        from lap_planner.report.markdown import readme_table
        readme_table(args.readme, table, f"bench-{suite}")


def run(args) -> int:
    import platform

    out = out_dir(args.out)
    if args.suite in ("online", "all"):
        _bench_online(args, out)
        if args.suite == "online":
            return 0
    if args.suite in ("plant", "all"):
        _bench_plant(args, out)
        if args.suite == "plant":
            return 0
    if args.suite in ("stint", "all"):
        _bench_stint(args, out)
        if args.suite == "stint":
            return 0
    if args.suite in ("frontier", "all"):
        _bench_frontier(args, out)
        if args.suite == "frontier":
            return 0
    for suite in (tuple(SUITES) if args.suite == "all" else (args.suite,)):
        plan, repeat = SUITES[suite]
        if args.ds:
            plan = [(t, m, ds, e, g) for t, m, e, g
                    in dict.fromkeys((t, m, e, g) for t, m, _, e, g in plan) for ds in args.ds]
        if args.transmissions:
            plan = [c for c in plan if c[0] in args.transmissions]
        repeat = args.repeat or repeat
        cases = []
        for transmission, thermal, ds, energy, grid in plan:
            cmd = [sys.executable, "-m", "lap_planner", "_bench-case", "--ds-m", str(ds),
                   "--transmission", transmission, "--thermal", thermal,
                   "--repeat", str(repeat), "--grid", grid]
            if energy is not None:
                cmd += ["--energy-mj", str(energy)]
            if suite == "nlp":
                cmd += ["--nlp"]
            if args.config:
                cmd += ["--config", args.config]
            if args.track:
                cmd += ["--track", args.track]
            say(f"bench {suite}: {transmission.upper()}, thermal {thermal}, ds = {ds:g} m, "
                f"{grid} grid ...")
            proc = subprocess.run(cmd, capture_output=True, text=True)
            if proc.returncode != 0:
                sys.stderr.write(proc.stderr)
                return proc.returncode
            cases.append(json.loads(proc.stdout.strip().splitlines()[-1]))
        report = {"suite": suite, "track": args.track or "default", "repeat": repeat,
                  "machine": {"cpus": os.cpu_count(), "python": platform.python_version()},
                  "timing": "best of `repeat` runs; wall = track + build (CVXPY expressions "
                            "and canonicalisation) + solver (Clarabel) + other (result "
                            "extraction, thermal re-simulation)",
                  "cases": cases}
        (out / f"{suite}.json").write_text(json.dumps(report, indent=2))
        table = _nlp_table(cases) if suite == "nlp" else _bench_table(cases)
        _publish(args, out, suite, table)
        print(f"wrote {out / (suite + '.json')}")
    return 0
