"""``lap-planner race``: simulator, planner and recorder as separate processes over DDS.

The three nodes run as their own Python processes (``python -m lap_planner.ros.<node>``,
what the installed ``planner``/``simulator``/``recorder`` executables run) on a
localhost-only DDS (``config/fastdds_localhost.xml``: UDP on 127.0.0.1, see ``dds_settings``)
with a domain id of their own. The simulator holds its clock until the planner has published
its reference plan, drives ``--laps`` laps and stops; then the planner and the recorder get
SIGINT (the recorder finishes ``race.mcap``). The summary combines the plant's laps (from the
simulator) with what the log shows (replans, latencies, fallbacks, topics).
"""

from __future__ import annotations

import bisect
import itertools
import json
import os
import random
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import yaml

from lap_planner.core.errors import RunError
from lap_planner.core.models.battery import RaceEnergy
from lap_planner.core.models.thermal import margins_degC
from lap_planner.core.params import NODE_NAMES, Config, to_mapping
from lap_planner.processes import signalled_at_parent_death
from lap_planner.ros.live import LIVE_HOST
from lap_planner.resources import resource_path

if TYPE_CHECKING:
    from lap_planner.ros.log_analysis import RaceLog

STOP_TIMEOUT_S = 20.0


# Settings that would take DDS off this machine or back onto shared memory (README "DDS on
# this machine"): removed from the environment of everything a race starts.
FOREIGN_DDS_SETTINGS = ("ROS_LOCALHOST_ONLY", "ROS_STATIC_PEERS", "ROS_DISCOVERY_SERVER",
                        "ROS_SUPER_CLIENT", "FASTDDS_BUILTIN_TRANSPORTS")


def dds_settings() -> dict[str, str]:
    """Localhost-only DDS: Fast DDS with the profile ``config/fastdds_localhost.xml`` (UDPv4
    bound to 127.0.0.1, unicast discovery, no shared memory), which SYSTEM_DEFAULT lets rule
    (LOCALHOST would add rmw_fastrtps's own shared-memory transport to it)."""
    profile = str(resource_path("config", "fastdds_localhost.xml"))
    return {"RMW_IMPLEMENTATION": "rmw_fastrtps_cpp",
            "ROS_AUTOMATIC_DISCOVERY_RANGE": "SYSTEM_DEFAULT",
            "FASTRTPS_DEFAULT_PROFILES_FILE": profile, "FASTDDS_DEFAULT_PROFILES_FILE": profile}


def ros_environment(domain_id: int | None = None, log_dir: Path | None = None) -> dict:
    """This process's environment with localhost-only DDS and its own domain id."""
    env = {k: v for k, v in os.environ.items() if k not in FOREIGN_DDS_SETTINGS}
    env.update(dds_settings())
    env["ROS_DOMAIN_ID"] = str(domain_id if domain_id is not None
                               else env.get("ROS_DOMAIN_ID") or random.randint(101, 199))
    env["ROS_PYTHON_CHECK_FIELDS"] = "1"
    env.setdefault("AMENT_PREFIX_PATH", sys.prefix)
    if log_dir is not None:
        env["ROS_LOG_DIR"] = str(log_dir)
    env["PYTHONUNBUFFERED"] = "1"
    return env


def write_params_file(cfg: Config, path: Path) -> Path:
    """The resolved configuration as a ROS 2 params file (what every node is started with)."""
    def plain(x):
        if isinstance(x, dict):
            return {k: plain(v) for k, v in x.items()}
        if isinstance(x, (list, tuple)):
            return [plain(v) for v in x]
        return x
    path.write_text(yaml.safe_dump({"/**": {"ros__parameters": plain(to_mapping(cfg))}},
                                   sort_keys=False))
    return path


def node_command(node: str, params: Path | None, *overrides: str) -> list[str]:
    cmd = [sys.executable, "-m", f"lap_planner.ros.{node}", "--ros-args"]
    if params is not None:
        cmd += ["--params-file", str(params)]
    for o in overrides:
        cmd += ["-p", o]
    return cmd


@dataclass
class Process:
    name: str
    popen: subprocess.Popen
    log: Path

    def stop(self, sig=signal.SIGINT, timeout: float = STOP_TIMEOUT_S) -> int:
        if self.popen.poll() is None:
            self.popen.send_signal(sig)
            try:
                self.popen.wait(timeout)
            except subprocess.TimeoutExpired:
                self.popen.kill()
                self.popen.wait()
        return self.popen.returncode


def start(name: str, cmd: list[str], env: dict, out: Path) -> Process:
    log = out / f"{name}.log"
    f = open(log, "w")
    return Process(name, subprocess.Popen(cmd, env=env, stdout=f, stderr=subprocess.STDOUT,
                                          stdin=subprocess.DEVNULL,
                                          preexec_fn=signalled_at_parent_death()), log)


def run_race(cfg: Config, laps: int, out: Path, say=print, live_port: int = 0,
             race_control: Path | None = None) -> dict:
    """Run the race, write race.mcap, summary.json and race.png into ``out``; the summary.
    ``live_port``: also stream it live to Foxglove on 127.0.0.1 at that port (0: no);
    ``race_control``: a schedule of neutralisations the simulator replays."""
    out.mkdir(parents=True, exist_ok=True)
    params = write_params_file(cfg, out / "config.yaml")
    log_dir = out / "ros_log"
    log_dir.mkdir(exist_ok=True)
    env = ros_environment(log_dir=log_dir)
    mcap = out / "race.mcap"
    sim_json = out / "simulator.json"
    for stale in (mcap, sim_json):
        stale.unlink(missing_ok=True)
    meta = out / "metadata.json"
    meta.write_text(json.dumps({"config": json.dumps(to_mapping(cfg)), "laps": str(laps)}))
    say(f"race: {laps} laps on {cfg.track.name}, real-time factor "
        f"{cfg.simulator.real_time_factor:g}, ROS_DOMAIN_ID {env['ROS_DOMAIN_ID']}, in {out}")
    procs = [start("recorder", node_command("recorder", None, f"output:={mcap}",
                                            "use_sim_time:=true", f"metadata_file:={meta}",
                                            f"live_port:={live_port}"),
                   env, out)]
    if live_port:
        say(f"race: live view on ws://{LIVE_HOST}:{live_port} (Foxglove: open connection, "
            "Foxglove WebSocket; layout docs/foxglove_layout.json)")
    procs.append(start("planner", node_command("planner", params, "use_sim_time:=true",
                                                    "min_subscribers:=2"),
                       env, out))
    control = [f"race_control_schedule:={Path(race_control).resolve()}"] if race_control else []
    sim = start("simulator", node_command("simulator", params, f"simulator.laps:={laps}",
                                          f"summary_file:={sim_json}", "wait_for_plan_s:=300.0",
                                          "min_subscribers:=2", *control), env, out)
    procs.append(sim)
    t0 = time.monotonic()
    told = 0
    try:
        while sim.popen.poll() is None:
            for p in procs[:-1]:
                if p.popen.poll() is not None:
                    raise RunError(f"race: the {p.name} stopped early (exit "
                                   f"{p.popen.returncode}); see {p.log}")
            told = _tell_laps(sim.log, told, say)
            time.sleep(0.5)
    finally:
        codes = {p.name: p.stop() for p in reversed(procs)}
    _tell_laps(sim.log, told, say)
    if codes["simulator"] != 0 or not sim_json.exists():
        raise RunError(f"race: the simulator failed (exit {codes['simulator']}); see "
                       f"{sim.log}")
    say(f"race: done in {time.monotonic() - t0:.0f} s wall; summarising {mcap}")
    from lap_planner.core.track import load_track
    from lap_planner.ros.log_analysis import read_log
    lap_length = load_track(cfg.track.name, cfg.planner.ds_m,
                            cfg.track.curvature_smoothing_m).length_m
    log = read_log(mcap, RaceEnergy.of(cfg).capacity_J, lap_length)  # the one read of the log
    summary = summarise(log, json.loads(sim_json.read_text()), cfg)
    summary["wall_time_s"] = time.monotonic() - t0
    summary["exit_codes"] = codes
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    plot_race(log, cfg, summary, out / "race.png")
    return summary


def _tell_laps(log: Path, told: int, say) -> int:
    """Progress: pass on the simulator's lap lines not yet told."""
    lines = [ln.split("]: ", 1)[-1] for ln in log.read_text(errors="replace").splitlines()
             if "]: lap " in ln]
    for line in lines[told:]:
        say(f"race: {line}")
    return len(lines)


def summarise(log: RaceLog, simulator: dict, cfg: Config) -> dict:
    """summary.json of a race: the plant's laps and what the log says about the planner,
    with the online planner's timing (``online``, as the benchmark reports it)."""
    from lap_planner.ros.log_analysis import (analyse, online_metrics, percentiles,
                                              prediction_error_degC)
    a = analyse(log)
    laps = simulator["laps"]
    plans = stint_plans(log) if cfg.planner.stint_laps > 0 else {}
    nan = {"p50": float("nan"), "p95": float("nan"), "max": float("nan")}
    return {
        "laps": simulator["laps"],
        "replans": len(a.replans),
        "replan_latency_s": percentiles(a.replan_latencies_s) or nan,
        "fallbacks": a.fallbacks,
        "replan_failures": a.replan_failures,
        "topics": log.topic_types,
        "message_counts": log.counts,
        "message_rates_hz": log.rates_hz,
        "setpoint_rate_hz": log.rates_hz.get("/lap_planner/setpoint"),
        "plant_max_temperature_degC": simulator["plant_max_temperature_degC"],
        "limit_degC": {n: getattr(cfg.plant.thermal.limit_degC, n) for n in NODE_NAMES},
        "simulator_fallback_s": simulator["fallback_steps"] * simulator["steps_s"],
        "lockstep_timeouts": simulator["lockstep_timeouts"],
        "simulated_time_s": simulator["simulated_time_s"],
        "online": online_metrics(a),
        # p95 after lap 1 of |the plan's prediction for now - the measured temperature|
        "prediction_error_degC": prediction_error_degC(
            log, after_s=laps[0]["lap_time_s"] if laps else float("inf")),
        "thermal_margin_degC": dict(zip(NODE_NAMES, map(float, margins_degC(cfg.thermal)))),
        "estimator": estimator_summary(planner_status(log)),
        # the motor protection below the plans (core.online): setpoints whose force it scaled
        "derated_setpoints": a.derated_setpoints,
        "stint": stint_summary(plans, laps),          # None without a stint plan
        # what the plant did under each neutralisation of the race control schedule (and,
        # in a race on one budget planned as a stint, what it saved and what became of it)
        "neutralisations": [
            dict(n, energy=None if RaceEnergy.of(cfg).refilled_at_line
                 else neutralisation_energy(n, plans, laps))
            for n in simulator.get("neutralisations", [])],
        # the plant's battery: its budget (a lap's, refilled at the line, or the race's), the
        # least it held and what was left at the end (the flag)
        "battery": simulator.get("battery"),
    }


def stint_plans(log: RaceLog) -> dict[int, tuple[list[float], list[float]]]:
    """The planner's stint plans as its status reported them: for the first made from each
    lap (``stint_first_lap``, 0-based), its laps' times [s] and energies [J]
    (``stint_lap_times_s``, ``stint_energy_J``)."""
    from lap_msgs_py import topics
    plans: dict[int, tuple[list[float], list[float]]] = {}
    for r in log.of(topics.DIAGNOSTICS):
        for st in r.item:
            first = st.values.get("stint_first_lap")
            if first is not None and int(first) not in plans:
                plans[int(first)] = tuple([float(x) for x in st.values[key].split(",")]
                                          for key in ("stint_lap_times_s", "stint_energy_J"))
    return plans


def _plan_of_lap(plans: dict, k: int) -> int | None:
    """The stint plan (its first lap) a lap ``k`` (0-based) was raced to: the latest made at
    or before its start."""
    return max((f for f in plans if f <= k), default=None)


def stint_summary(plans: dict, laps: list[dict]) -> dict | None:
    """Planned against achieved per lap of a race planned as a stint (``planner.stint_laps``):
    the planner's stint plans (``stint_plans``); a lap's plan is the latest one made at or
    before its start. None if no stint plan was made."""
    if not plans:
        return None
    rows = []
    for k, lap in enumerate(laps):
        made = _plan_of_lap(plans, k)
        times, energies = plans[made] if made is not None else (None, None)
        rows.append({"lap": lap["number"], "achieved_s": lap["lap_time_s"],
                     "planned_s": None if made is None else times[k - made],
                     "plan_from_lap": None if made is None else made + 1,
                     "energy_used_J": lap["energy_used_J"],
                     "planned_energy_J": None if made is None else energies[k - made]})
    start = plans[min(plans)][0]
    achieved = sum(lap["lap_time_s"] for lap in laps)
    planned_total = sum(start[:len(laps)])
    return {"plans": len(plans), "planned_from_lap": min(plans) + 1,
            "planned_total_s": planned_total, "achieved_total_s": achieved,
            "gap_percent": 100.0 * (achieved / planned_total - 1.0), "laps": rows}


def neutralisation_energy(n: dict, plans: dict, laps: list[dict]) -> dict | None:
    """What a neutralisation ``n`` (the simulator's record) did to a race's one budget: the
    energy the laps it touched saved against the stint plan they were raced to before it
    (``saved_J``: that plan's energy for them less what they drew), and what the laps after
    it drew against that plan (``used_after_J``, and per lap: that plan's energy, the plan's
    the lap was raced to, what it drew). None without a stint plan or a lap after it."""
    ends = list(itertools.accumulate(lap["lap_time_s"] for lap in laps))
    first = bisect.bisect_right(ends, n["at_s"])         # the lap it began in (0-based)
    last = bisect.bisect_right(ends, n["until_s"])       # ... and ended in
    before = _plan_of_lap(plans, first)
    if before is None or last >= len(laps) - 1:
        return None

    def energy(plan: int, k: int) -> float:              # plan ``plan``'s energy for lap k
        planned = plans[plan][1]
        return planned[k - plan] if k - plan < len(planned) else 0.0

    saved = sum(energy(before, k) - laps[k]["energy_used_J"] for k in range(first, last + 1))
    after = [{"lap": laps[k]["number"], "planned_before_J": energy(before, k),
              "planned_J": energy(_plan_of_lap(plans, k), k),
              "used_J": laps[k]["energy_used_J"]} for k in range(last + 1, len(laps))]
    return {"plan_before_from_lap": before + 1, "saved_J": saved,
            "used_J": n["start_energy_J"] - n["end_energy_J"],
            "used_after_J": sum(a["used_J"] - a["planned_before_J"] for a in after),
            "laps_after": after}


def planner_status(log: RaceLog) -> dict:
    """The values of the planner's last status in the log ({} if it sent none)."""
    from lap_msgs_py import topics
    last = {}
    for r in log.of(topics.DIAGNOSTICS):
        for st in r.item:
            if "replans" in st.values:
                last = st.values
    return last


def estimator_summary(status: dict) -> dict:
    """What the planner's loss estimator had learnt by the end of the race (its last status
    ``status``): a loss scale per node and its standard deviation."""
    from lap_planner.core.estimation import LossEstimator
    learnt = LossEstimator.from_status(status)
    if learnt is None:
        return {"model": "none"}
    return {"model": "EKF on the network, a loss scale per node (core.estimation)",
            "loss_scale": dict(zip(NODE_NAMES, map(float, learnt[0]))),
            "loss_scale_sd": dict(zip(NODE_NAMES, map(float, learnt[1]))),
            "frozen": status.get("estimator_frozen") == "True"}


def plot_race(log: RaceLog, cfg: Config, summary: dict, path: Path) -> None:
    from lap_planner.report.plots import pyplot_agg, save_figure
    from lap_planner.ros.log_analysis import series
    plt = pyplot_agg()
    d = series(log)
    fig, ax = plt.subplots(3, 1, figsize=(11, 9), sharex=True)
    ax[0].plot(d["t_position"], d["v_mps"] * 3.6, lw=0.8, label="speed")
    ax[0].plot(d["t_setpoint"], d["v_target_mps"] * 3.6, lw=0.6, alpha=0.7, label="target")
    ax[0].set_ylabel("km/h")
    ax[1].plot(d["t_setpoint"], d["F_m_N"] / 1e3, lw=0.6, label="force setpoint [kN]")
    ax[1].plot(d["t_setpoint"], d["gamma"], lw=0.8, label="ratio")
    for i, n in enumerate(NODE_NAMES):
        line, = ax[2].plot(d["t_temperature"], d["theta_degC"][i], lw=0.8, label=n)
        ax[2].axhline(getattr(cfg.plant.thermal.limit_degC, n), color=line.get_color(), ls=":",
                      lw=0.8)
    ax[2].set_ylabel("degC")
    ax[2].set_xlabel("simulated time [s]")
    t = 0.0
    for lap in summary["laps"]:
        t += lap["lap_time_s"]
        for a in ax:
            a.axvline(t, color="k", lw=0.6, alpha=0.5)
        ax[0].text(t, ax[0].get_ylim()[1], f" lap {lap['number']}: {lap['lap_time_s']:.2f} s",
                   va="top", ha="right", fontsize=8)
    for a in ax:
        a.legend(loc="lower left", fontsize=7, ncol=6)
    lat = summary["replan_latency_s"]
    fig.suptitle(f"{cfg.track.name}: {len(summary['laps'])} laps, {summary['replans']} replans "
                 f"(p95 {lat['p95']:.2f} s), {summary['fallbacks']} fallbacks")
    save_figure(fig, ax, path)
