"""The ``lap-planner`` command.

Exit status: 0 success; 2 bad input (one line on stderr naming the file or option, the field,
the value and what is allowed); 3 infeasible scenario or solver failure.
Set ``LAP_PLANNER_DEBUG=1`` to see the traceback of an unexpected internal error.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from lap_planner.core.errors import ConfigError, LapPlannerError, one_line, quiet_numerics

PROG = "lap-planner"


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):           # one line, exit 2 (argparse prints usage too)
        sys.stderr.write(f"{self.prog}: error: {message} (see {PROG} --help)\n")
        sys.exit(2)


def _say(msg: str) -> None:
    print(f"{PROG}: {msg}", file=sys.stderr, flush=True)


# --------------------------------------------------------------------------------------------
# Shared option handling
# --------------------------------------------------------------------------------------------

# flag -> (dotted config path, conversion to SI)
_OVERRIDES = {
    "track": ("track.name", lambda x: x),
    "transmission": ("transmission.type", lambda x: x),
    "energy_mj": ("battery.energy_budget_J", lambda x: x * 1e6),
    "ds_m": ("track.ds_m", lambda x: x),
}


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise argparse.ArgumentTypeError(f"{text!r}; allowed: a whole number >= 1")
    return value


def _add_setup_options(p: argparse.ArgumentParser, grid: bool = True) -> None:
    """--config, --track (and --ds-m): what every command that loads a car and a track takes."""
    p.add_argument("--config", metavar="FILE", help="YAML config (default: the packaged one)")
    p.add_argument("--track", metavar="NAME|FILE",
                   help="authored track name (le_mans, short) or a track file "
                        "(authored .yaml or racetrack-database .csv)")
    if grid:
        p.add_argument("--ds-m", type=float, metavar="X", help="grid step [m]")


def _thermal(text: str):
    from lap_planner.core.models.scenario import scenario
    try:
        return scenario(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _add_scenario_options(p: argparse.ArgumentParser, thermal: str = "off") -> None:
    """The setup options plus the scenario: transmission, thermal scenario, energy budget."""
    from lap_planner.core.models.scenario import SCENARIOS
    from lap_planner.core.models.transmission import TRANSMISSIONS
    _add_setup_options(p)
    p.add_argument("--transmission", choices=tuple(TRANSMISSIONS))
    p.add_argument("--thermal", type=_thermal, default=SCENARIOS[thermal],
                   metavar="|".join(SCENARIOS))
    p.add_argument("--energy-mj", type=float, metavar="X", help="energy budget per lap [MJ]")


def _add_nlp_option(p: argparse.ArgumentParser) -> None:
    p.add_argument("--nlp", action="store_true",
                   help="refine with the full NLP (Problem 1, CasADi/IPOPT)")


def _resolve_config(args):
    from lap_planner.core.params import load_config, with_overrides
    cfg = load_config(args.config)
    for attr, (dotted, conv) in _OVERRIDES.items():
        value = getattr(args, attr, None)
        if value is not None:
            cfg = with_overrides(cfg, {dotted: conv(value)},
                                 source="--" + attr.replace("_", "-"))
    return cfg


def _check_available(args) -> None:
    if args.nlp and not args.thermal.constrained:
        raise ConfigError("--nlp: Problem 1 includes the thermal network; allowed with "
                          "--thermal cold-start or long-run")


def _setup(args):
    """The resolved config, the output folder and the track of a command."""
    from lap_planner.core.track import load_track
    cfg = _resolve_config(args)
    out = _out_dir(args.out)
    track = load_track(cfg.track.name, cfg.track.ds_m, cfg.track.curvature_smoothing_m)
    return cfg, out, track


def _out_dir(path: str) -> Path:
    out = Path(path)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(f"--out {path}: cannot create the output folder ({exc.strerror})"
                          ) from None
    return out


# --------------------------------------------------------------------------------------------
# solve
# --------------------------------------------------------------------------------------------

def cmd_solve(args) -> int:
    from lap_planner.core import results
    from lap_planner.core.models.transmission import transmission
    from lap_planner.core.scp import refine_with_nlp, solve_lap

    _check_available(args)
    cfg, out, track = _setup(args)
    what = f"Algorithm 1, {args.thermal}" if args.thermal.constrained else "Problem 2"
    _say(f"track {track.name}: {track.length_m:.0f} m, {track.n_points} points of "
         f"{track.ds_m:.2f} m; solving {what} ({cfg.transmission.type.upper()}, "
         f"{cfg.battery.energy_budget_J / 1e6:g} MJ)")
    result = solve_lap(track, cfg, args.thermal, progress=_say)
    refined = refine_with_nlp(track, cfg, result, progress=_say) if args.nlp else None
    if refined is not None and refined.lap is None:
        _say(f"warning: Problem 1 did not converge ({refined.nlp.return_status}); keeping "
             "Algorithm 1's solution (nlp.status = "
             f"{refined.nlp.status} in summary.json)")
    data = results.write_all(out, result, track, cfg, refined)
    sol = result.solution
    ratio = transmission(cfg).symbol
    if not result.converged:
        _say(f"warning: Algorithm 1 did not converge in {cfg.algorithm.max_iterations} "
             f"iterations (last max|v - vbar| = {result.history[-1].dv_inf_mps:.2e} m/s > "
             f"{cfg.algorithm.tolerance_mps:g}); the result is the last iterate "
             "(raise algorithm.max_iterations)")
    hottest = max(data["max_temperature_degC"].items(), key=lambda kv: kv[1])
    print(f"lap time {sol.lap_time_s:.3f} s ({cfg.transmission.type.upper()}, {ratio} = "
          f"{sol.design_ratio:.4f}, thermal {args.thermal}, energy "
          f"{sol.energy_used_J / 1e6:.2f} of {cfg.battery.energy_budget_J / 1e6:g} MJ, "
          f"limiting node {data['limiting_node'] or 'none'}, hottest {hottest[0]} "
          f"{hottest[1]:.1f} degC, {len(result.history)} solves in {result.wall_time_s:.2f} s); "
          f"wrote {out}/summary.json, profile.csv, plot.png")
    if refined is not None and refined.lap is not None:
        print(f"Problem 1 (NLP): lap time {refined.nlp.lap_time_s:.3f} s "
              f"({-data['nlp']['lap_time_gain_s']:+.4f} s), {refined.nlp.iterations} IPOPT "
              f"iterations in {refined.nlp.solve_time_s:.2f} s")
    return 0


# --------------------------------------------------------------------------------------------
# reproduce
# --------------------------------------------------------------------------------------------

def cmd_reproduce(args) -> int:
    from lap_planner.core import reproduce, results

    cfg, out, track = _setup(args)
    _say(f"reproducing the thesis' case studies on {track.name} ({len(reproduce.CASES)} cases)")
    res = reproduce.run_cases(track, cfg, progress=_say)
    for name, r in res.items():
        results.write_all(_out_dir(str(out / name)), r, track, reproduce.case_config(cfg, name))
    table = reproduce.markdown(track, cfg, res)
    (out / "reproduction.md").write_text(table)
    if args.readme:
        try:
            reproduce.update_readme(Path(args.readme), table)
        except (OSError, ValueError) as exc:
            raise ConfigError(f"--readme {args.readme}: {exc}") from None
    print(table)
    print(f"wrote {out}/reproduction.md and one folder per case")
    return 0


def cmd_optimality(args) -> int:
    from lap_planner.core.optimality import study

    if not args.thermal.constrained:
        raise ConfigError("--thermal off: the optimality study needs cold-start or long-run")
    cfg, out, track = _setup(args)
    print(study(track, cfg, args.thermal, out, progress=_say))
    print(f"wrote {out}/optimality.md and optimality.png")
    return 0


def cmd_identify(args) -> int:
    from lap_planner.core import identify as idf
    from lap_planner.core.results import plot_identification

    cfg, out, track = _setup(args)
    _say(f"identifying the convex model from the plant along the unconstrained lap of "
         f"{track.name}")
    report, trace, q, network = idf.identify(track, cfg, args.regeneration_fraction)
    (out / "identification.json").write_text(json.dumps(report, indent=2))
    text = idf.markdown(report)
    (out / "identification.md").write_text(text)
    plot_identification(out / "identification.png", trace, q, network)
    print(text)
    print(f"wrote {out}/identification.md, identification.json, identification.png")
    return 0


def cmd_validate(args) -> int:
    from lap_planner.core import identify as idf
    from lap_planner.core.results import plot_validation, write_summary
    from lap_planner.core.scp import solve_lap

    cfg, out, track = _setup(args)
    lap = solve_lap(track, cfg, args.thermal, progress=_say)
    _say(f"driving the plan on the plant at dt = {args.dt_s:g} s")
    data, (plant_t, run) = idf.validate(track, cfg, lap, args.dt_s)
    data.update(thermal=args.thermal.name, transmission=cfg.transmission.type, track=track.name)
    write_summary(out / "validation.json", data)
    plot_validation(out / "validation.png", lap, plant_t, run, cfg,
                    f"{track.name}, {cfg.transmission.type.upper()}, {args.thermal}: "
                    "plan (solid) and plant (dashed)")
    drift = data["temperature_drift_degC"]
    print("temperature drift [degC]: " + ", ".join(f"{n} {v:.2f}" for n, v in drift.items())
          + f"; battery drift {data['battery_drift_pct']:.2f} %; lap plan "
          f"{data['lap_time_plan_s']:.3f} s, plant {data['lap_time_plant_s']:.3f} s; "
          f"wrote {out}/validation.json, validation.png")
    return 0


# --------------------------------------------------------------------------------------------
# bench
# --------------------------------------------------------------------------------------------

def _bench_case(args) -> int:
    """One benchmark case in a fresh process (so its peak memory is its own)."""
    import resource

    from lap_planner.core.scp import solve_lap
    from lap_planner.core.track import load_track

    cfg = _resolve_config(args)
    runs = []
    for _ in range(args.repeat):
        t0 = time.perf_counter()
        track = load_track(cfg.track.name, cfg.track.ds_m, cfg.track.curvature_smoothing_m)
        t_track = time.perf_counter() - t0
        result = solve_lap(track, cfg, args.thermal)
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
            "lap_time_s": result.solution.lap_time_s})
        if args.nlp:
            from lap_planner.core.scp import refine_with_nlp
            r = refine_with_nlp(track, cfg, result).nlp
            runs[-1].update(nlp_status=r.status, nlp_return_status=r.return_status,
                            nlp_iterations=r.iterations, nlp_setup_s=r.setup_time_s,
                            nlp_solve_s=r.solve_time_s, nlp_lap_time_s=r.lap_time_s,
                            nlp_max_dv_mps=r.max_dv_mps, nlp_max_violation=r.max_violation)
    best = min(runs, key=lambda r: r["wall_s"])
    best = dict(best, wall_median_s=statistics.median(r["wall_s"] for r in runs),
                n_points=track.n_points, ds_m=track.ds_m, transmission=cfg.transmission.type,
                thermal=args.thermal.name, energy_budget_J=cfg.battery.energy_budget_J,
                peak_rss_MB=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0)
    print(json.dumps(best))
    return 0


SUITES = {
    # name -> list of (transmission, thermal, ds, energy_MJ or None) ; repeat count
    "problem2": ([(t, "off", ds, None) for t in ("fgt", "cvt")
                  for ds in (40.0, 20.0, 10.0, 5.0)], 3),
    "algorithm1": ([(t, m, 10.0, None) for t in ("fgt", "cvt")
                    for m in ("cold-start", "long-run")]
                   + [("fgt", "long-run", ds, None) for ds in (40.0, 20.0, 5.0)], 1),
    "nlp": ([(t, m, 10.0, e) for t in ("fgt", "cvt") for m in ("cold-start", "long-run")
             for e in (50.0, 30.0)], 1),
}


def _bench_table(cases: list[dict]) -> str:
    def num(x, fmt):
        return "-" if x is None else format(x, fmt)
    lines = ["| transmission | thermal | ds [m] | N | wall [s] | build | solver | other | "
             "Problem 2 [s] | first build | update/it | solver/it | Problem 3 solves | "
             "IPM iterations | peak RSS [MB] | lap [s] |",
             "|" + "---|" * 16]
    for c in cases:
        lines.append(
            f"| {c['transmission'].upper()} | {c['thermal']} | {c['ds_m']:.0f} | "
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


class _cpu_load:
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
    from lap_planner.ros.log_analysis import analyse, online_metrics
    from lap_planner.ros.race import run_race
    from lap_planner.core.params import with_overrides
    cfg = with_overrides(_resolve_config(args), {"simulator.real_time_factor":
                                                 args.real_time_factor},
                         source="--real-time-factor")
    laps = args.laps or 1
    with _cpu_load(args.load):
        summary = run_race(cfg, laps, out / "online_race", say=_say)
    m = online_metrics(analyse(out / "online_race" / "race.mcap"))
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
    (out / "online.md").write_text(table)
    print(f"online:\n{table}")
    if args.readme:
        from lap_planner.core.reproduce import update_readme
        try:
            update_readme(Path(args.readme), table, "bench-online")
        except (OSError, ValueError) as exc:
            raise ConfigError(f"--readme {args.readme}: {exc}") from None


def _bench_plant(args, out: Path) -> None:
    """Plant simulation speed: simulated seconds per wall second at 10 ms and 1 ms steps,
    driving the long-run plan of the default track."""
    from lap_planner.core.plant import Plant
    from lap_planner.core.scp import solve_lap
    from lap_planner.core.track import load_track
    cfg = _resolve_config(args)
    track = load_track(cfg.track.name, cfg.track.ds_m, cfg.track.curvature_smoothing_m)
    lap = solve_lap(track, cfg, "long-run")
    p = lap.solution.profile
    rows = []
    for dt in (0.01, 0.001):
        _say(f"bench plant: dt = {dt * 1e3:g} ms ...")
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
    (out / "plant.md").write_text(table)
    print(f"plant:\n{table}")
    if args.readme:
        from lap_planner.core.reproduce import update_readme
        update_readme(Path(args.readme), table, "bench-plant")


def cmd_bench(args) -> int:
    import platform

    out = _out_dir(args.out)
    if args.suite in ("online", "all"):
        _bench_online(args, out)
        if args.suite == "online":
            return 0
    if args.suite in ("plant", "all"):
        _bench_plant(args, out)
        if args.suite == "plant":
            return 0
    for suite in (tuple(SUITES) if args.suite == "all" else (args.suite,)):
        plan, repeat = SUITES[suite]
        if args.ds:
            plan = [(t, m, ds, e) for t, m, e in dict.fromkeys((t, m, e) for t, m, _, e in plan)
                    for ds in args.ds]
        if args.transmissions:
            plan = [c for c in plan if c[0] in args.transmissions]
        repeat = args.repeat or repeat
        cases = []
        for transmission, thermal, ds, energy in plan:
            cmd = [sys.executable, "-m", "lap_planner", "_bench-case", "--ds-m", str(ds),
                   "--transmission", transmission, "--thermal", thermal,
                   "--repeat", str(repeat)]
            if energy is not None:
                cmd += ["--energy-mj", str(energy)]
            if suite == "nlp":
                cmd += ["--nlp"]
            if args.config:
                cmd += ["--config", args.config]
            if args.track:
                cmd += ["--track", args.track]
            _say(f"bench {suite}: {transmission.upper()}, thermal {thermal}, ds = {ds:g} m ...")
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
        (out / f"{suite}.md").write_text(table)
        print(f"{suite}:\n{table}")
        if args.readme:
            from lap_planner.core.reproduce import update_readme
            try:
                update_readme(Path(args.readme), table, f"bench-{suite}")
            except (OSError, ValueError) as exc:
                raise ConfigError(f"--readme {args.readme}: {exc}") from None
        print(f"wrote {out / (suite + '.json')}")
    return 0


# --------------------------------------------------------------------------------------------
# race, recover, replay
# --------------------------------------------------------------------------------------------

def cmd_race(args) -> int:
    from lap_planner.core.params import with_overrides
    from lap_planner.ros.race import run_race
    cfg = _resolve_config(args)
    if args.real_time_factor is not None:
        cfg = with_overrides(cfg, {"simulator.real_time_factor": args.real_time_factor},
                             source="--real-time-factor")
    out = _out_dir(args.out)
    from lap_planner.core.track import load_track
    load_track(cfg.track.name, cfg.track.ds_m, cfg.track.curvature_smoothing_m)   # bad: exit 2
    summary = run_race(cfg, args.laps, out, say=lambda m: print(m, file=sys.stderr))
    for lap in summary["laps"]:
        peak = max(lap["max_temperature_degC"].items(), key=lambda kv: kv[1])
        print(f"lap {lap['number']}: {lap['lap_time_s']:.3f} s, {lap['energy_used_J'] / 1e6:.2f} "
              f"MJ, hottest {peak[0]} {peak[1]:.1f} degC")
    lat = summary["replan_latency_s"]
    print(f"{summary['replans']} replans (latency p50 {lat['p50']:.2f} s, p95 {lat['p95']:.2f} s,"
          f" max {lat['max']:.2f} s), {summary['fallbacks']} fallbacks; wrote "
          f"{out / 'race.mcap'}, {out / 'summary.json'}, {out / 'race.png'}")
    return 0 if len(summary["laps"]) == args.laps else 3


def cmd_recover(args) -> int:
    from lap_planner.ros.bag import check_mcap, recover
    src = check_mcap(args.log)
    dst = Path(args.out) if args.out else src.with_name(src.stem + ".recovered.mcap")
    if dst.is_dir() or not dst.parent.is_dir():
        raise ConfigError(f"--out {dst}: allowed: a file path in an existing folder")
    if dst.resolve() == src.resolve():
        raise ConfigError(f"--out {dst}: must differ from the damaged file")
    try:
        res = recover(src, dst)
    except OSError as exc:
        raise ConfigError(f"--out {dst}: cannot write ({exc.strerror or exc})") from None
    state = "was complete" if res.complete else "was cut short or damaged"
    for off, length, why in res.damaged:
        _say(f"warning: {src}: skipped {length} damaged bytes at byte {off} ({why})")
    if res.lost:
        _say(f"warning: {res.lost} messages lost with the definition of their channel")
    print(f"{src} {state}: {res.messages} messages on {res.channels} topics written to {dst}")
    return 0


def cmd_replay(args) -> int:
    from lap_planner.ros.bag import MAX_RATE, MAX_WAIT_S, MIN_RATE, check_log
    if not MIN_RATE <= args.rate <= MAX_RATE:
        raise ConfigError(f"--rate {args.rate:g}: allowed: a number from {MIN_RATE:g} to "
                          f"{MAX_RATE:g}")
    if not 0 <= args.wait_s <= MAX_WAIT_S:
        raise ConfigError(f"--wait-s {args.wait_s:g}: allowed: 0 to {MAX_WAIT_S:g} s")
    log = check_log(args.log, decode=True)
    if args.compare:
        from lap_planner.ros.compare import compare_setpoints
        cfg = _resolve_config(args)
        report = compare_setpoints(log, cfg, progress=lambda m: print(m, file=sys.stderr))
        print(json.dumps(report, indent=2))
        return 0 if report["within_tolerance"] else 1
    from lap_planner.ros.race import node_command, ros_environment
    cmd = node_command("replayer", None, f"log:={log}", f"rate:={args.rate}",
                       f"wait_for_subscribers_s:={args.wait_s}")
    return subprocess.call(cmd, env=ros_environment())


# --------------------------------------------------------------------------------------------
# main
# --------------------------------------------------------------------------------------------

def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog=PROG, description="Thermal-aware minimum-lap-time planner for "
                                            "battery-electric race cars.")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser,
                                metavar="{solve,race,replay,recover,reproduce,optimality,"
                                        "identify,validate,bench}")

    p = sub.add_parser("solve", help="solve the lap-time problem offline")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    _add_scenario_options(p)
    _add_nlp_option(p)
    p.set_defaults(func=cmd_solve)

    p = sub.add_parser("race", help="closed-loop race: simulator, planner and recorder over "
                                    "ROS 2 on localhost")
    p.add_argument("--laps", type=_positive_int, default=3, help="laps to drive (default 3)")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    _add_setup_options(p, grid=False)
    p.add_argument("--transmission", choices=("fgt", "cvt"))
    p.add_argument("--energy-mj", type=float, metavar="X", help="energy budget per lap [MJ]")
    p.add_argument("--real-time-factor", type=float, metavar="X",
                   help="simulated / wall time (default from the config: 5; 0 = no pacing)")
    p.set_defaults(func=cmd_race)

    p = sub.add_parser("replay", help="publish a recorded log back onto ROS 2, or compare a "
                                      "planner's setpoints with it (--compare)")
    p.add_argument("log", metavar="LOG.mcap")
    p.add_argument("--rate", type=float, default=1.0, help="replay speed (default 1)")
    p.add_argument("--wait-s", type=float, default=0.0,
                   help="wait up to this long for subscribers before starting")
    p.add_argument("--compare", action="store_true",
                   help="re-run the planner on the recorded inputs and compare its setpoints "
                        "with the recorded ones (offline, no ROS traffic)")
    _add_setup_options(p, grid=False)
    p.set_defaults(func=cmd_replay)

    p = sub.add_parser("recover", help="make a finished MCAP file from one whose writer was "
                                       "killed")
    p.add_argument("log", metavar="LOG.mcap")
    p.add_argument("--out", metavar="FILE", help="default: LOG.recovered.mcap")
    p.set_defaults(func=cmd_recover)

    p = sub.add_parser("reproduce", help="run the thesis' case studies, write a markdown table")
    p.add_argument("--out", default="out/reproduce", metavar="DIR")
    _add_setup_options(p)
    p.add_argument("--readme", metavar="FILE", help="also replace the table in this README")
    p.set_defaults(func=cmd_reproduce)

    p = sub.add_parser("optimality", help="the thesis' optimality checks of Algorithm 1")
    p.add_argument("--out", default="out/optimality", metavar="DIR")
    _add_scenario_options(p, thermal="long-run")
    p.set_defaults(func=cmd_optimality)

    p = sub.add_parser("identify", help="identify the convex model from the reference plant")
    p.add_argument("--out", default="out/identify", metavar="DIR")
    _add_setup_options(p)
    p.add_argument("--regeneration-fraction", type=float, default=0.5, metavar="X")
    p.set_defaults(func=cmd_identify)

    p = sub.add_parser("validate", help="drive a plan on the reference plant, report drift")
    p.add_argument("--out", required=True, metavar="DIR")
    _add_scenario_options(p)
    p.add_argument("--dt-s", type=float, default=0.01, metavar="X", help="plant time step")
    p.set_defaults(func=cmd_validate)

    p = sub.add_parser("bench", help="benchmark Problem 2, Algorithm 1, the NLP, the plant, "
                                     "the online planner")
    p.add_argument("--out", default="bench", metavar="DIR")
    _add_setup_options(p, grid=False)
    p.add_argument("--suite", choices=("problem2", "algorithm1", "nlp", "plant", "online",
                                       "all"), default="all")
    p.add_argument("--laps", type=_positive_int, help="laps of the online suite (default 1)")
    p.add_argument("--real-time-factor", type=float, default=1.0, metavar="X",
                   help="pace of the online suite (default 1: real time, as in a car)")
    p.add_argument("--load", type=int, default=0, choices=range(0, 9), metavar="N",
                   help="online suite: N CPU-bound processes beside the race (rates under "
                        "load; default 0)")
    p.add_argument("--ds", type=float, nargs="+", help="grid steps (default: per suite)")
    p.add_argument("--transmissions", nargs="+", choices=("fgt", "cvt"))
    p.add_argument("--repeat", type=int, help="runs per case (default: 3 / 1 per suite)")
    p.add_argument("--readme", metavar="FILE", help="also replace the tables in this README")
    p.set_defaults(func=cmd_bench)

    p = sub.add_parser("_bench-case")          # internal: one case of `bench`
    _add_scenario_options(p)
    _add_nlp_option(p)
    p.add_argument("--repeat", type=int, default=3)
    p.set_defaults(func=_bench_case)
    return parser


def main(argv: list[str] | None = None) -> int:
    quiet_numerics()
    try:
        args = build_parser().parse_args(argv)
    except SystemExit as exc:                # --help, or a usage error (already printed)
        return int(exc.code or 0)
    try:
        return args.func(args)
    except LapPlannerError as exc:
        print(f"{PROG}: error: {one_line(exc)}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:                 # a bug: say so in one line, traceback on request
        if os.environ.get("LAP_PLANNER_DEBUG"):
            raise
        print(f"{PROG}: internal error: {type(exc).__name__}: {exc} "
              "(set LAP_PLANNER_DEBUG=1 for the traceback)", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
