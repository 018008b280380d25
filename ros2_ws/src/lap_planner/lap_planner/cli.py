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

from lap_planner.core.errors import ConfigError, LapPlannerError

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


def _add_scenario_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", metavar="FILE", help="YAML config (default: the packaged one)")
    p.add_argument("--track", metavar="NAME|FILE",
                   help="authored track name (le_mans, short) or a track file "
                        "(authored .yaml or racetrack-database .csv)")
    p.add_argument("--transmission", choices=("fgt", "cvt"))
    p.add_argument("--thermal", choices=("off", "cold-start", "long-run"), default="off")
    p.add_argument("--energy-mj", type=float, metavar="X", help="energy budget per lap [MJ]")
    p.add_argument("--ds-m", type=float, metavar="X", help="grid step [m]")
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
    if args.nlp:
        raise ConfigError("--nlp: the nonlinear Problem 1 is not available in this version")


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
    from lap_planner.core.scp import solve_lap
    from lap_planner.core.track import load_track

    _check_available(args)
    cfg = _resolve_config(args)
    out = _out_dir(args.out)
    track = load_track(cfg.track.name, cfg.track.ds_m, cfg.track.curvature_smoothing_m)
    what = "Problem 2" if args.thermal == "off" else f"Algorithm 1, {args.thermal}"
    _say(f"track {track.name}: {track.length_m:.0f} m, {track.n_points} points of "
         f"{track.ds_m:.2f} m; solving {what} ({cfg.transmission.type.upper()}, "
         f"{cfg.battery.energy_budget_J / 1e6:g} MJ)")
    result = solve_lap(track, cfg, args.thermal, progress=_say)
    data = results.write_all(out, result, track, cfg)
    sol = result.solution
    ratio = "gamma_max" if cfg.is_cvt else "gamma_1"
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
    return 0


# --------------------------------------------------------------------------------------------
# bench
# --------------------------------------------------------------------------------------------

def _bench_case(args) -> int:
    """One benchmark case in a fresh process (so its peak memory is its own)."""
    import resource

    from lap_planner.core.ocp import solve_problem2
    from lap_planner.core.track import load_track

    cfg = _resolve_config(args)
    runs = []
    for _ in range(args.repeat):
        t0 = time.perf_counter()
        track = load_track(cfg.track.name, cfg.track.ds_m, cfg.track.curvature_smoothing_m)
        t_track = time.perf_counter() - t0
        sol = solve_problem2(track, cfg)
        wall = time.perf_counter() - t0
        st = sol.stats
        runs.append({"wall_s": wall, "track_s": t_track, "build_s": st.build_time_s,
                     "compile_s": st.compile_time_s, "solver_s": st.solver_time_s,
                     "overhead_s": wall - t_track - st.build_time_s - st.compile_time_s
                     - st.solver_time_s, "iterations": st.iterations,
                     "lap_time_s": sol.lap_time_s})
    best = min(runs, key=lambda r: r["wall_s"])
    best = dict(best, wall_median_s=statistics.median(r["wall_s"] for r in runs),
                n_points=track.n_points, ds_m=track.ds_m, transmission=cfg.transmission.type,
                peak_rss_MB=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0)
    print(json.dumps(best))
    return 0


def cmd_bench(args) -> int:
    out = _out_dir(args.out)
    cases = []
    for transmission in args.transmissions:
        for ds in args.ds:
            cmd = [sys.executable, "-m", "lap_planner", "_bench-case", "--ds-m", str(ds),
                   "--transmission", transmission, "--repeat", str(args.repeat)]
            if args.config:
                cmd += ["--config", args.config]
            if args.track:
                cmd += ["--track", args.track]
            _say(f"bench: Problem 2, {transmission.upper()}, ds = {ds:g} m ...")
            proc = subprocess.run(cmd, capture_output=True, text=True)
            if proc.returncode != 0:
                sys.stderr.write(proc.stderr)
                return proc.returncode
            cases.append(json.loads(proc.stdout.strip().splitlines()[-1]))
    import platform
    report = {"problem": "Problem 2 (SOCP, CVXPY + Clarabel)", "track": args.track or "default",
              "repeat": args.repeat, "machine": {"cpus": os.cpu_count(),
                                                 "python": platform.python_version()},
              "timing": "best of `repeat` runs in one process; wall = track + build + compile "
                        "+ solver + overhead (result extraction)",
              "cases": cases}
    (out / "problem2.json").write_text(json.dumps(report, indent=2))
    head = (f"{'trans':5} {'ds_m':>5} {'N':>5} {'wall_s':>7} {'build':>6} {'compile':>7} "
            f"{'solver':>7} {'other':>6} {'iter':>4} {'peak_MB':>7} {'lap_s':>9}")
    print(head)
    for c in cases:
        other = c["track_s"] + c["overhead_s"]
        print(f"{c['transmission']:5} {c['ds_m']:5.1f} {c['n_points']:5d} {c['wall_s']:7.3f} "
              f"{c['build_s']:6.3f} {c['compile_s']:7.3f} {c['solver_s']:7.3f} {other:6.3f} "
              f"{c['iterations']:4d} {c['peak_rss_MB']:7.0f} {c['lap_time_s']:9.3f}")
    print(f"wrote {out / 'problem2.json'}")
    return 0


# --------------------------------------------------------------------------------------------
# main
# --------------------------------------------------------------------------------------------

def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog=PROG, description="Thermal-aware minimum-lap-time planner for "
                                            "battery-electric race cars.")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    p = sub.add_parser("solve", help="solve the lap-time problem offline")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    _add_scenario_options(p)
    p.set_defaults(func=cmd_solve)

    p = sub.add_parser("bench", help="benchmark Problem 2 at several grid steps")
    p.add_argument("--out", default="bench", metavar="DIR")
    p.add_argument("--config", metavar="FILE")
    p.add_argument("--track", metavar="NAME|FILE")
    p.add_argument("--ds", type=float, nargs="+", default=[40.0, 20.0, 10.0, 5.0])
    p.add_argument("--transmissions", nargs="+", choices=("fgt", "cvt"),
                   default=["fgt", "cvt"])
    p.add_argument("--repeat", type=int, default=3)
    p.set_defaults(func=cmd_bench)

    p = sub.add_parser("_bench-case")          # internal: one case of `bench`
    p.add_argument("--config")
    p.add_argument("--track")
    p.add_argument("--transmission", choices=("fgt", "cvt"))
    p.add_argument("--ds-m", type=float)
    p.add_argument("--repeat", type=int, default=3)
    p.set_defaults(func=_bench_case, energy_mj=None)
    return parser


def main(argv: list[str] | None = None) -> int:
    try:
        args = build_parser().parse_args(argv)
    except SystemExit as exc:                # --help, or a usage error (already printed)
        return int(exc.code or 0)
    try:
        return args.func(args)
    except LapPlannerError as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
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
