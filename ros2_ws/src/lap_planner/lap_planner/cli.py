"""The ``lap-planner`` command.

Exit status: 0 success; 2 bad input (one line on stderr naming the file or option, the field,
the value and what is allowed); 3 infeasible scenario or solver failure.
Set ``LAP_PLANNER_DEBUG=1`` to see the traceback of an unexpected internal error.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

from lap_planner.core.errors import ConfigError, LapPlannerError, one_line, quiet_numerics
from lap_planner.core.params import COPPER_COEFF_PERK, NODE_NAMES, POWER_PIECES, SPEED_KNOTS
from lap_planner.options import (PROG, add_grid_option, add_nlp_option, add_scenario_options,
                                 add_setup_options, check_available, copper_coefficient,
                                 number_in, out_dir, positive_int, power_pieces,
                                 resolve_config, say, setup, speed_knots)


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):           # one line, exit 2 (argparse prints usage too)
        sys.stderr.write(f"{self.prog}: error: {message} (see {PROG} --help)\n")
        sys.exit(2)


# --------------------------------------------------------------------------------------------
# solve
# --------------------------------------------------------------------------------------------

def cmd_solve(args) -> int:
    from lap_planner.core.grid import GRIDS
    from lap_planner.core.models.transmission import transmission
    from lap_planner.core.scp import margin_cost_s, refine_with_nlp
    from lap_planner.report import files

    check_available(args)
    cfg, out, track = setup(args)
    what = f"Algorithm 1, {args.thermal}" if args.thermal.constrained else "Problem 2"
    say(f"track {track.name}: {track.length_m:.0f} m, {track.n_points} points of "
        f"{track.spacing_text()}; solving {what} ({cfg.transmission.type.upper()}, "
        f"{cfg.battery.energy_budget_J / 1e6:g} MJ, {args.grid} grid)")
    gridded = GRIDS[args.grid].solve(track, cfg, args.thermal, progress=say)
    track, result = gridded.track, gridded.result
    refined = refine_with_nlp(track, cfg, result, progress=say) if args.nlp else None
    if refined is not None and refined.lap is None:
        say(f"warning: Problem 1 did not converge ({refined.nlp.return_status}); keeping "
            "Algorithm 1's solution (nlp.status = "
            f"{refined.nlp.status} in summary.json)")
    cost = margin_cost_s(track, cfg, result)
    if cost is not None:
        say(f"thermal margins cost {cost:+.3f} s (Problem 3 without them at the same speed)")
    data = files.write_all(out, result, track, cfg, refined,
                           extra={"margin_cost_s": cost,
                                  "grid": {"kind": args.grid,
                                           "nodes_per_round": list(gridded.nodes_per_round)}})
    sol = result.solution
    ratio = transmission(cfg).symbol
    if not result.converged:
        say(f"warning: Algorithm 1 did not converge in {cfg.algorithm.max_iterations} "
            f"iterations (last max|v - vbar| = {result.history[-1].dv_inf_mps:.2e} m/s > "
            f"{cfg.algorithm.tolerance_mps:g}); the result is the last iterate "
            "(raise algorithm.max_iterations)")
    hottest = max(data["max_temperature_degC"].items(), key=lambda kv: kv[1])
    print(f"lap time {sol.lap_time_s:.3f} s ({cfg.transmission.type.upper()}, {ratio} = "
          f"{sol.design_ratio:.4f}, thermal {args.thermal}, energy "
          f"{sol.energy_used_J / 1e6:.2f} of {cfg.battery.energy_budget_J / 1e6:g} MJ, "
          f"limiting node {data['limiting_node'] or 'none'}, hottest {hottest[0]} "
          f"{hottest[1]:.1f} degC, {len(result.history)} solves"
          + (f" in the last of {len(gridded.nodes_per_round)} rounds on "
             f"{track.n_points} nodes" if args.grid == "adaptive" else "")
          + f" in {result.wall_time_s:.2f} s); "
          f"wrote {out}/summary.json, profile.csv, plot.png")
    if refined is not None and refined.lap is not None:
        print(f"Problem 1 (NLP): lap time {refined.nlp.lap_time_s:.3f} s "
              f"({-data['nlp']['lap_time_gain_s']:+.4f} s), {refined.nlp.iterations} IPOPT "
              f"iterations in {refined.nlp.solve_time_s:.2f} s")
    sens = data["sensitivities"]
    if sens is not None:
        worth = ", ".join(f"{n} {v:+.4f}" for n, v in sens["limit_s_per_K"].items()
                          if abs(v) >= 5e-5)
        print(f"sensitivities ({sens['source']}): energy {sens['energy_s_per_MJ']:+.4f} s/MJ; "
              f"limits [s/K] {worth or 'none binds'}")
    return 0


# --------------------------------------------------------------------------------------------
# reproduce
# --------------------------------------------------------------------------------------------

def cmd_reproduce(args) -> int:
    from lap_planner.core import reproduce
    from lap_planner.report import files, markdown

    cfg, out, track = setup(args)
    say(f"reproducing the thesis' case studies on {track.name} ({len(reproduce.CASES)} cases)")
    res = reproduce.run_cases(track, cfg, progress=say)
    for name, r in res.items():
        files.write_all(out_dir(str(out / name)), r, track, reproduce.case_config(cfg, name))
    table = markdown.reproduction(track, cfg, res)
    (out / "reproduction.md").write_text(table)
    if args.readme:
        markdown.readme_table(args.readme, table, "reproduction")
    print(table)
    print(f"wrote {out}/reproduction.md and one folder per case")
    return 0


def cmd_optimality(args) -> int:
    from lap_planner.core.optimality import study
    from lap_planner.report.markdown import write_optimality

    if not args.thermal.constrained:
        raise ConfigError("--thermal off: the optimality study needs cold-start or long-run")
    cfg, out, track = setup(args)
    print(write_optimality(out, study(track, cfg, args.thermal, progress=say)))
    print(f"wrote {out}/optimality.md and optimality.png")
    return 0


def cmd_identify(args) -> int:
    from lap_planner.core import identify as idf
    from lap_planner.report.markdown import identification
    from lap_planner.report.plots import plot_identification

    if args.log:
        return identify_from_log(args)
    cfg, out, track = setup(args)
    say(f"identifying the convex model from the plant along the unconstrained lap of "
        f"{track.name}")
    report, traces, network = idf.identify(track, cfg, args.regeneration_fraction,
                                           speed_knots=args.speed_knots,
                                           power_pieces=args.power_pieces,
                                           copper_coeff_perK=args.copper_coeff,
                                           network_drive=args.network_drive,
                                           power_terms=not args.no_power_terms,
                                           planned_laps=not args.no_planned_laps, progress=say)
    (out / "identification.json").write_text(json.dumps(report, indent=2))
    (out / "config.yaml").write_text(idf.identified_config_yaml(cfg, report))
    text = identification(report)
    (out / "identification.md").write_text(text)
    plot_identification(out / "identification.png", traces[0], network)
    print(text)
    print(f"wrote {out}/identification.md, identification.json, identification.png and "
          f"config.yaml (the configuration with this model: --config {out}/config.yaml)")
    return 0


def identify_from_log(args) -> int:
    """``identify --log``: the loss scales of the configured model from a race log."""
    from lap_planner.core.log_fit import fit_loss_scales
    from lap_planner.report.markdown import log_identification
    from lap_planner.ros.bag import check_log
    from lap_planner.ros.log_analysis import read_log, thermal_telemetry
    from lap_planner.ros.race import estimator_summary, planner_status

    path = check_log(args.log, decode=True)
    cfg, out = resolve_config(args), out_dir(args.out)
    from lap_planner.core.models.battery import RaceEnergy
    log = read_log(path, RaceEnergy.of(cfg).capacity_J)
    say(f"fitting a loss scale per node to the temperatures of {path}")
    try:
        fit = fit_loss_scales(cfg.thermal, thermal_telemetry(log, cfg))
    except ConfigError as exc:
        raise ConfigError(f"--log {path}: {exc}") from None
    online = estimator_summary(planner_status(log))
    report = {"source": {"log": str(path), "duration_s": log.duration_s}, **fit.as_dict(),
              "online_estimate": online}
    if "loss_scale" in online:           # how many sds apart the two estimates are
        report["agreement_sd"] = {n: abs(report["loss_scale"][n] - online["loss_scale"][n])
                                  / max(1e-12, math.hypot(report["loss_scale_sd"][n],
                                                          online["loss_scale_sd"][n]))
                                  for n in report["loss_scale"]}
    (out / "identification.json").write_text(json.dumps(report, indent=2))
    text = log_identification(report)
    (out / "identification.md").write_text(text)
    print(text)
    print(f"wrote {out}/identification.md, identification.json")
    return 0


def cmd_validate(args) -> int:
    from lap_planner.core import identify as idf
    from lap_planner.core.scp import solve_lap
    from lap_planner.report.files import write_summary
    from lap_planner.report.plots import plot_validation

    cfg, out, track = setup(args)
    lap = solve_lap(track, cfg, args.thermal, progress=say)
    say(f"the plan's duty cycle on the plant's motor, and the car driving the plan on the "
        f"plant, at dt = {args.dt_s:g} s")
    data, curves = idf.validate(track, cfg, lap, args.dt_s)
    data.update(thermal=args.thermal.name, transmission=cfg.transmission.type, track=track.name)
    write_summary(out / "validation.json", data)
    plot_validation(out / "validation.png", lap, curves, cfg,
                    f"{track.name}, {cfg.transmission.type.upper()}, {args.thermal}: plan "
                    "(solid), plant under its duty cycle (dashed), driving it (dotted)")

    def drifts(d):
        return ", ".join(f"{n} {v:.2f}" for n, v in d["temperature_drift_degC"].items()) + \
            f" degC, battery {d['battery_drift_pct']:.2f} %"
    driven = data["driven"]
    print(f"drift, the plan's duty cycle on the plant: {drifts(data)}\n"
          f"drift, the car driving the plan on the plant: {drifts(driven)}; lap plan "
          f"{data['lap_time_plan_s']:.3f} s, plant {driven['lap_time_plant_s']:.3f} s\n"
          f"wrote {out}/validation.json, validation.png")
    return 0


# --------------------------------------------------------------------------------------------
# race, recover, replay
# --------------------------------------------------------------------------------------------

def cmd_bench(args) -> int:
    from lap_planner import bench
    return bench.run(args)


def cmd_bench_case(args) -> int:
    from lap_planner import bench
    return bench.run_case(args)


def cmd_frontier(args) -> int:
    from lap_planner.core.frontier import EnergyAxis, LimitAxis, frontier, parse_span
    from lap_planner.core.params import NODE_NAMES
    from lap_planner.report import files

    def span(text: str, axis, where: str):
        try:
            return parse_span(text, axis, where)
        except ValueError as exc:
            raise ConfigError(str(exc)) from None
    if args.limit_span:                                 # --limit-degC NODE=A:B:N
        node, _, text = args.limit_span.partition("=")
        where = f"--limit-degC {args.limit_span}"
        if node not in NODE_NAMES:
            raise ConfigError(f"{where}: allowed: NODE=A:B:N with NODE one of "
                              f"{', '.join(NODE_NAMES)}")
        if not args.thermal.constrained:
            raise ConfigError(f"{where}: a limit frontier needs --thermal cold-start or "
                              "long-run")
        axis = LimitAxis(node)
    else:
        axis, text, where = EnergyAxis(), args.energy_span, f"--energy-mj {args.energy_span}"
    values = span(text, axis, where) if text or args.limit_span else None   # before writing
    cfg, out, track = setup(args)
    if values is None:                                  # 0.6 to 1 times the budget
        budget = cfg.battery.energy_budget_J / 1e6
        values = span(f"{0.6 * budget:g}:{budget:g}:9", axis, "--energy-mj")
    unit = axis.unit
    say(f"track {track.name}: {track.length_m:.0f} m, {track.n_points} points; the frontier "
        f"of the {axis.name} from {values[0] / axis.scale:g} to {values[-1] / axis.scale:g} "
        f"{unit} at {values.size} points ({cfg.transmission.type.upper()}, thermal "
        f"{args.thermal})")
    t0 = time.perf_counter()
    points = frontier(track, cfg, args.thermal, axis, values, progress=say)
    title = (f"{track.name}, {cfg.transmission.type.upper()}, thermal {args.thermal}: lap time "
             f"against the {axis.name}")
    files.write_frontier(out, points, axis, title)
    solved = [p for p in points if p.status == "ok"]
    print(f"frontier of the {axis.name}: {len(solved)} of {len(points)} points solved in "
          f"{time.perf_counter() - t0:.1f} s" + (
              f", lap {solved[0].lap_time_s:.3f} s at {solved[0].value / axis.scale:g} {unit}"
              f" to {solved[-1].lap_time_s:.3f} s at {solved[-1].value / axis.scale:g} {unit}"
              if solved else "") + f"; wrote {out}/frontier.csv, frontier.png")
    if not solved:
        say(f"no point of the frontier has a feasible lap ({points[-1].reason})")
        return 3
    return 0


def start_state(text: str | None, coolant_degC: float):
    """--start-degC NODE=V,...: the stint's start temperatures (6,), the coolant's where a
    node is not named."""
    values = dict.fromkeys(NODE_NAMES, coolant_degC)
    for item in (text or "").split(","):
        if not item.strip():
            continue
        node, _, value = item.partition("=")
        node = node.strip()
        try:
            number = float(value)
        except ValueError:
            number = math.nan
        if node not in values or not math.isfinite(number):
            raise ConfigError(f"--start-degC {item.strip()!r}; allowed: NODE=degC pairs, "
                              "comma separated, NODE one of " + ", ".join(NODE_NAMES))
        values[node] = number
    return list(values.values())


def cmd_stint(args) -> int:
    from lap_planner.core.race_control import SpeedCap
    from lap_planner.core.stint import (NeutralisedLap, check_request, neutralisation_table,
                                        plan_stint)
    from lap_planner.report import files

    if args.thermal.name != "cold-start":
        raise ConfigError(f"--thermal {args.thermal}: a stint runs from a state; allowed: "
                          "cold-start (the default) or a state given with --start-degC")
    if args.stint_energy_mj is not None and args.energy_mj is not None:
        raise ConfigError("--energy-mj and --stint-energy-mj: allowed: one of them (a budget "
                          "per lap or one for the stint)")
    cfg, out, track = setup(args)
    start = start_state(args.start_degC, cfg.thermal.coolant_temperature_degC)
    budget = None if args.stint_energy_mj is None else args.stint_energy_mj * 1e6
    cap = args.neutralisation_kph / 3.6
    check_request(track, cfg, args.laps, args.method, start, budget,
                  NeutralisedLap(lap=1, cap=SpeedCap(cap)) if args.neutralisation_table
                  else None)
    say(f"track {track.name}: {track.length_m:.0f} m, {track.n_points} points of "
        f"{track.spacing_text()}; a stint of {args.laps} laps ({args.method}, "
        f"{cfg.transmission.type.upper()}, " + (f"{args.stint_energy_mj:g} MJ for the stint)"
                                               if budget else
                                               f"{cfg.battery.energy_budget_J / 1e6:g} MJ a lap)"))
    result = plan_stint(track, cfg, args.laps, args.method, start_degC=start,
                        stint_budget_J=budget, progress=say)
    block = None
    if args.neutralisation_table:
        cases = neutralisation_table(track, cfg, result, cap, budget, progress=say)
        files.write_neutralisation(out, result, cases)
        block = files.neutralisation_block(result, cases, cap)
    data = files.write_stint(out, result, cfg, block)
    for k, lap in enumerate(data["laps"], start=1):
        hot = max(lap["max_temperature_degC"].items(), key=lambda kv: kv[1])
        print(f"lap {k}: {lap['lap_time_s']:.3f} s, {lap['energy_used_J'] / 1e6:.2f} MJ, "
              f"hottest {hot[0]} {hot[1]:.1f} degC")
    if not result.converged:
        say("warning: Algorithm 1 did not converge in every solve (summary.json `solves`); "
            "the result is the last iterate (raise algorithm.max_iterations)")
    print(f"stint {result.total_time_s:.3f} s over {args.laps} laps ({result.method}, "
          f"energy {data['energy_used_J'] / 1e6:.2f} MJ, {len(data['history'])} solves in "
          f"{result.wall_time_s:.2f} s); wrote {out}/summary.json, profile.csv, plot.png"
          + (", neutralisation.csv" if block else ""))
    for case in (block or {}).get("cases", []):
        print(f"neutralisation on lap {case['lap']} ({args.neutralisation_kph:g} km/h): stint "
              f"{case['stint_time_s']:.3f} s ({case['time_lost_s']:+.3f} s), laps after it "
              f"{case['energy_after_J'] / 1e6:.2f} MJ (planned "
              f"{case['planned_energy_after_J'] / 1e6:.2f})")
    return 0


def cmd_sweep(args) -> int:
    from lap_planner import sweep
    return sweep.run(args)


def _check_free(port: int) -> None:
    """--live-port: a port the live view can listen on (before the race starts)."""
    import socket
    from lap_planner.ros.live import LIVE_HOST
    with socket.socket() as s:
        try:
            s.bind((LIVE_HOST, port))
        except OSError as exc:
            raise ConfigError(f"--live-port {port}: cannot listen on {LIVE_HOST}:{port} "
                              f"({exc.strerror}); allowed: a free port from 1 to 65535") from None


def cmd_race(args) -> int:
    from lap_planner.core.params import with_overrides
    from lap_planner.ros.race import run_race
    cfg = resolve_config(args)
    if args.real_time_factor is not None:
        cfg = with_overrides(cfg, {"simulator.real_time_factor": args.real_time_factor},
                             source="--real-time-factor")
    if args.stint_energy_mj is not None and not (math.isfinite(args.stint_energy_mj)
                                                 and args.stint_energy_mj > 0):
        raise ConfigError(f"--stint-energy-mj {args.stint_energy_mj:g}: allowed: a budget "
                          "> 0 MJ for the race")
    if args.stint_energy_mj is not None and not args.stint:
        raise ConfigError(f"--stint-energy-mj {args.stint_energy_mj:g}: allowed: with --stint "
                          "(one budget for a race planned as a stint)")
    if args.stint:
        cfg = with_overrides(cfg, {"planner.stint_laps": args.laps}, source="--stint")
    if args.stint_energy_mj is not None:
        cfg = with_overrides(cfg, {"battery.stint_budget_J": args.stint_energy_mj * 1e6},
                             source="--stint-energy-mj")
    out = out_dir(args.out)
    from lap_planner.core.track import load_track
    load_track(cfg.track.name, cfg.track.ds_m, cfg.track.curvature_smoothing_m)   # bad: exit 2
    if args.live:
        _check_free(args.live_port)
    if args.race_control:
        from lap_planner.core.race_control import load_race_control
        load_race_control(args.race_control, cfg.vehicle.top_speed_mps)     # bad: exit 2
    summary = run_race(cfg, args.laps, out, say=lambda m: print(m, file=sys.stderr),
                       live_port=args.live_port if args.live else 0,
                       race_control=args.race_control)
    for lap in summary["laps"]:
        peak = max(lap["max_temperature_degC"].items(), key=lambda kv: kv[1])
        print(f"lap {lap['number']}: {lap['lap_time_s']:.3f} s, {lap['energy_used_J'] / 1e6:.2f} "
              f"MJ, hottest {peak[0]} {peak[1]:.1f} degC")
    for n in summary.get("neutralisations", []):
        hot = dict(zip(NODE_NAMES, n["start_temperature_degC"]))
        cool = dict(zip(NODE_NAMES, n["end_temperature_degC"]))
        print(f"neutralisation {n['at_s']:g}-{n['until_s']:g} s at {n['cap_mps'] * 3.6:.0f} km/h:"
              f" top speed under it {n['max_speed_mps'] * 3.6:.2f} km/h (down to it after "
              f"{n['settle_s'] or float('nan'):.1f} s), end-windings {hot['ew']:.1f} -> "
              f"{cool['ew']:.1f} degC")
        e = n.get("energy")
        if e:
            print(f"  energy: {e['used_J'] / 1e6:.2f} MJ drawn under it, "
                  f"{e['saved_J'] / 1e6:+.2f} MJ saved against the stint plan from lap "
                  f"{e['plan_before_from_lap']}; the laps after drew "
                  f"{e['used_after_J'] / 1e6:+.2f} MJ against that plan")
    stint = summary.get("stint")
    if stint:
        print(f"stint strategy: {stint['achieved_total_s']:.3f} s against the plan's "
              f"{stint['planned_total_s']:.3f} s from the start ({stint['gap_percent']:+.2f} %),"
              f" {stint['plans']} stint plans")
    battery = summary.get("battery")
    if battery and not battery["refilled_at_line"]:
        print(f"battery: {battery['end_energy_J'] / 1e6:.3f} of {battery['capacity_J'] / 1e6:g} "
              f"MJ left at the flag (the least it held: {battery['min_energy_J'] / 1e6:.3f} MJ)")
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
        say(f"warning: {src}: skipped {length} damaged bytes at byte {off} ({why})")
    if res.lost:
        say(f"warning: {res.lost} messages lost with the definition of their channel")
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
        cfg = resolve_config(args)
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
                                metavar="{solve,stint,frontier,sweep,race,replay,recover,reproduce,"
                                        "optimality,identify,validate,bench}")

    p = sub.add_parser("solve", help="solve the lap-time problem offline")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    add_scenario_options(p)
    add_nlp_option(p)
    add_grid_option(p)
    p.set_defaults(func=cmd_solve)

    p = sub.add_parser("frontier", help="the energy frontier: lap time against the energy "
                       "per lap, with d lap time / d energy at each budget")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder (frontier.csv)")
    add_scenario_options(p, thermal="long-run", energy=False)
    axes = p.add_mutually_exclusive_group()
    axes.add_argument("--energy-mj", dest="energy_span", metavar="A:B:N",
                      help="N budgets per lap from A to B MJ (default: 0.6 to 1 times the "
                           "config's budget, 9 budgets)")
    axes.add_argument("--limit-degC", dest="limit_span", metavar="NODE=A:B:N",
                      help="instead: N limits of one node (sf, rt, pm, st, wd, ew) from A to "
                           "B degC, at the config's energy budget")
    p.set_defaults(func=cmd_frontier)

    p = sub.add_parser("stint", help="a whole stint: N laps planned together, the motor's "
                       "temperatures carried from lap to lap")
    p.add_argument("--laps", type=positive_int, required=True, help="laps of the stint")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    add_scenario_options(p, thermal="cold-start")
    p.add_argument("--stint-energy-mj", type=float, metavar="X",
                   help="instead of --energy-mj (a budget per lap): one budget for the stint "
                        "[MJ] (needs --method stacked)")
    p.add_argument("--start-degC", metavar="NODE=V,...",
                   help="start temperatures of named nodes [degC] (the others: the coolant's); "
                        "default: a cold start")
    p.add_argument("--method", choices=("stacked", "independent"), default="stacked",
                   help="stacked: the laps as one problem (the stint's optimum, default); "
                        "independent: each lap planned alone from where the last left, "
                        "ending no hotter than the long run's start (the planner's rule, "
                        "the baseline)")
    p.add_argument("--neutralisation-table", action="store_true",
                   help="also: for every lap, the stint re-planned under a neutralisation of "
                        "that lap (neutralisation.csv: the new per-lap targets)")
    p.add_argument("--neutralisation-kph", type=number_in(18.0, 400.0, float, " km/h"),
                   default=80.0, metavar="X",
                   help="the neutralisation's speed cap (default 80 km/h, a full course "
                        "yellow)")
    p.set_defaults(func=cmd_stint)

    p = sub.add_parser("sweep", help="a design sweep: one solve per point over config keys, "
                       "local processes or a Dask cluster; resumable")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder (results.csv)")
    add_scenario_options(p)
    add_nlp_option(p)
    p.add_argument("--set", action="append", required=True, metavar="KEY=V1,V2,...",
                   help="a swept config key (dotted name) and its values, or KEY=A:B:N "
                        "(N values from A to B); repeat for more keys (a grid of them all)")
    p.add_argument("--random", type=positive_int, metavar="N",
                   help="N random points instead of the grid (A:B:N keys uniform in [A, B])")
    p.add_argument("--seed", type=int, default=0, help="seed of --random (default 0)")
    p.add_argument("--workers", type=number_in(1, 256), default=os.cpu_count() or 1,
                   metavar="N", help="local worker processes (default: one per core)")
    p.add_argument("--scheduler", metavar="ADDR",
                   help="solve on the Dask cluster of this scheduler (tcp://HOST:PORT) "
                        "instead of local processes")
    p.set_defaults(func=cmd_sweep)

    p = sub.add_parser("race", help="closed-loop race: simulator, planner and recorder over "
                                    "ROS 2 on localhost")
    p.add_argument("--laps", type=positive_int, default=3, help="laps to drive (default 3)")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    add_setup_options(p, grid=False)
    p.add_argument("--transmission", choices=("fgt", "cvt"))
    p.add_argument("--energy-mj", type=float, metavar="X", help="energy budget per lap [MJ]")
    p.add_argument("--race-control", metavar="FILE",
                   help="a schedule of neutralisations (YAML list of {at_s, until_s, cap_kph, "
                        "start_m, end_m}) the simulator replays on /race_control/speed_cap")
    p.add_argument("--stint", action="store_true",
                   help="race strategy: the planner plans the race as a stint of --laps laps "
                        "(re-solved at every line) and each replan ends on its targets")
    p.add_argument("--stint-energy-mj", type=float, metavar="X",
                   help="with --stint: one budget for the race [MJ], never refilled at the "
                        "line (instead of --energy-mj each lap)")
    p.add_argument("--live", action="store_true",
                   help="stream the race live to Foxglove (WebSocket server on 127.0.0.1)")
    p.add_argument("--live-port", type=number_in(1, 65535), default=8765, metavar="P",
                   help="port of the live view (default 8765, Foxglove's)")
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
    add_setup_options(p, grid=False)
    p.set_defaults(func=cmd_replay)

    p = sub.add_parser("recover", help="make a finished MCAP file from one whose writer was "
                                       "killed")
    p.add_argument("log", metavar="LOG.mcap")
    p.add_argument("--out", metavar="FILE", help="default: LOG.recovered.mcap")
    p.set_defaults(func=cmd_recover)

    p = sub.add_parser("reproduce", help="run the thesis' case studies, write a markdown table")
    p.add_argument("--out", default="out/reproduce", metavar="DIR")
    add_setup_options(p)
    p.add_argument("--readme", metavar="FILE", help="also replace the table in this README")
    p.set_defaults(func=cmd_reproduce)

    p = sub.add_parser("optimality", help="the thesis' optimality checks of Algorithm 1")
    p.add_argument("--out", default="out/optimality", metavar="DIR")
    add_scenario_options(p, thermal="long-run")
    p.set_defaults(func=cmd_optimality)

    p = sub.add_parser("identify", help="identify the convex model from the reference plant")
    p.add_argument("--out", default="out/identify", metavar="DIR")
    add_setup_options(p)
    p.add_argument("--regeneration-fraction", type=float, default=0.5, metavar="X")
    p.add_argument("--speed-knots", type=speed_knots, default=SPEED_KNOTS, metavar="K",
                   help="motor speeds of the loss table (1: one Q_i for all speeds, the "
                        f"thesis' form; default {SPEED_KNOTS})")
    p.add_argument("--power-pieces", type=power_pieces, default=POWER_PIECES, metavar="K",
                   help="chords of the plant's power envelope past the knee added to (13) "
                        f"(0: the thesis' one line; default {POWER_PIECES})")
    p.add_argument("--copper-coeff", type=copper_coefficient, default=COPPER_COEFF_PERK,
                   metavar="BETA", help="the windings' temperature factor 1 + BETA (theta - "
                   f"20 degC) [1/K] (0: the thesis' form; default {COPPER_COEFF_PERK}, "
                   "copper)")
    p.add_argument("--network-drive", choices=("plant", "model"), default="plant",
                   help="fit the network under the plant's own losses (default: the plant's "
                        "network) or under the fitted ones (the thesis' way)")
    p.add_argument("--no-power-terms", action="store_true",
                   help="fit each node's loss as a quadratic form only (the thesis' form), "
                        "without the convex terms h(p) and p^4 of the motor power")
    p.add_argument("--log", metavar="LOG.mcap",
                   help="fit the configured model's loss scale per node to a race log's "
                        "temperatures instead (thermal replay)")
    p.add_argument("--no-planned-laps", action="store_true",
                   help="fit appendix B's duty cycle only, without the planner's own laps")
    p.set_defaults(func=cmd_identify)

    p = sub.add_parser("validate", help="drive a plan on the reference plant, report drift")
    p.add_argument("--out", required=True, metavar="DIR")
    add_scenario_options(p)
    p.add_argument("--dt-s", type=float, default=0.01, metavar="X", help="plant time step")
    p.set_defaults(func=cmd_validate)

    p = sub.add_parser("bench", help="benchmark Problem 2, Algorithm 1, the NLP, the plant, "
                                     "the online planner, stints, the frontier")
    p.add_argument("--out", default="bench", metavar="DIR")
    add_setup_options(p, grid=False)
    p.add_argument("--suite", choices=("problem2", "algorithm1", "nlp", "plant", "online",
                                       "stint", "frontier", "all"), default="all")
    p.add_argument("--laps", type=positive_int,
                   help="laps of the online suite (default 1) and the stint suite (10)")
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
    add_scenario_options(p)
    add_nlp_option(p)
    add_grid_option(p)
    p.add_argument("--repeat", type=int, default=3)
    p.set_defaults(func=cmd_bench_case)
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
