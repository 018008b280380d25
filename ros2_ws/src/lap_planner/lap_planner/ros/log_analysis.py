"""What a race log says: message counts and rates, replans, latencies, fallbacks; series.

``read_log`` reads a finished MCAP written by the recorder once, decoding every message with
its ROS type into core types (``ros.convert`` alone knows field names); the summary, the
plot, the benchmark and ``replay --compare`` all work from that one ``RaceLog``.
"""

from __future__ import annotations

import collections
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from lap_msgs_py import topics
from lap_planner.core.params import NODE_NAMES
from lap_planner.ros import convert
from lap_planner.ros.bag import deserialize, iter_log


@dataclass(frozen=True)
class Record:
    """One message of the log as a core type: ``item`` is a TrackPosition, BatteryReading,
    NodeTemperature, (stamp, Command) of a setpoint, (stamp, Plan or None) of a plan, the
    stamp of a /clock, or a list of Status; ``log_ns`` the recorder's ROS time of reception
    (simulated under ``use_sim_time``), ``publish_ns`` its wall time of reception."""

    topic: str
    item: object
    publish_ns: int
    log_ns: int = 0


@dataclass(frozen=True)
class RaceLog:
    """Every message of a race log, decoded once, in log order."""

    records: list
    counts: dict
    rates_hz: dict                 # messages per second of log (simulated) time
    topic_types: dict
    duration_s: float

    def of(self, topic: str) -> list:
        return [r for r in self.records if r.topic == topic]


def read_log(path: str | Path, allocation_J: float, lap_length_m: float | None = None
             ) -> RaceLog:
    """The log at ``path`` in one pass; ``allocation_J`` the energy per lap that battery
    messages report their percentage of; plans are decoded whole when the lap length they
    are indexed by is given (``lap_length_m``), else to their stamps only."""
    counts = collections.Counter()
    first, last, types, records = {}, {}, {}, []
    for m in iter_log(path):
        counts[m.topic] += 1
        types[m.topic] = m.type_name
        first.setdefault(m.topic, m.log_time_ns)
        last[m.topic] = m.log_time_ns
        item = _decode(m, allocation_J, lap_length_m)
        if item is not None:
            records.append(Record(m.topic, item, m.publish_time_ns, m.log_time_ns))
    span = {t: (last[t] - first[t]) * 1e-9 for t in counts}
    rates = {t: (counts[t] - 1) / span[t] if span[t] > 0 else 0.0 for t in counts}
    duration = (max(last.values()) - min(first.values())) * 1e-9 if counts else 0.0
    return RaceLog(records=records, counts=dict(counts), rates_hz=rates, topic_types=types,
                   duration_s=duration)


def _decode(m, allocation_J: float, lap_length_m: float | None):
    topic = m.topic
    if topic == topics.CLOCK:
        return convert.clock_from_msg(deserialize(m))
    if topic == topics.TRACK_POSITION:
        return convert.track_position_from_msg(deserialize(m))
    if topic == topics.BATTERY:
        return convert.battery_from_msg(deserialize(m), allocation_J)
    if topic.startswith(topics.MOTOR_TEMPERATURE_PREFIX):
        return convert.temperature_from_msg(deserialize(m),
                                            topic[len(topics.MOTOR_TEMPERATURE_PREFIX):])
    if topic == topics.SETPOINT:
        return convert.setpoint_from_msg(deserialize(m))
    if topic == topics.PLAN:
        msg = deserialize(m)
        if lap_length_m is None:
            return convert.stamp_of(msg), None
        return convert.plan_from_msg(msg, lap_length_m)
    if topic == topics.DIAGNOSTICS:
        return convert.status_from_msg(deserialize(m))
    if topic == topics.SPEED_CAP:
        msg = deserialize(m)
        return convert.stamp_of(msg), convert.speed_cap_from_msg(msg)
    return None


@dataclass(frozen=True)
class Replan:
    """A replan as its status reported it: the time of the state it started from and the
    time it was taken into use [simulated s], its latency [wall s]."""

    planned_from_s: float
    accepted_s: float
    latency_s: float


@dataclass(frozen=True)
class LogAnalysis:
    """What the planner did, from its status and setpoints (counts and rates: the RaceLog)."""

    replans: list                  # Replan, in the order they were taken into use
    replan_failures: int
    fallbacks: int
    derated_setpoints: int         # setpoints the motor protection scaled (core.online)
    setpoints: np.ndarray          # (K, 2): stamp [simulated ns], reception at the
    #                                recorder [wall ns]
    clock_wall_ns: dict            # /clock stamp [simulated ns] -> its reception [wall ns]

    @property
    def replan_latencies_s(self) -> list[float]:
        return [r.latency_s for r in self.replans]


# the planner's running counts in its status; a restarted planner (a new session) counts anew
COUNTERS = ("fallbacks", "replan_failures", "derated_setpoints")


def analyse(log: RaceLog) -> LogAnalysis:
    """Replans, fallbacks and timings of a race log."""
    replans: dict = {}
    per_session = collections.defaultdict(lambda: dict.fromkeys(COUNTERS, 0))
    clock_wall, setpoints = {}, []
    for r in log.records:
        if r.topic == topics.CLOCK:
            clock_wall.setdefault(int(round(r.item * 1e9)), r.publish_ns)
        elif r.topic == topics.SETPOINT:
            setpoints.append((int(round(r.item[0] * 1e9)), r.publish_ns))
        elif r.topic == topics.DIAGNOSTICS:
            for st in r.item:
                v = st.values
                session = v.get("session", "")
                key = (session, v.get("planned_from_s"))
                if key[1] is not None and key not in replans:     # the status of a replan
                    replans[key] = Replan(float(key[1]), st.stamp_s,
                                          float(v["replan_latency_s"]))
                agg = per_session[session]
                for name in COUNTERS:
                    agg[name] = max(agg[name], int(v.get(name, 0)))
    totals = {name: sum(a[name] for a in per_session.values()) for name in COUNTERS}
    return LogAnalysis(replans=sorted(replans.values(), key=lambda r: r.accepted_s),
                       **totals, setpoints=np.array(setpoints).reshape(-1, 2),
                       clock_wall_ns=clock_wall)


def online_metrics(a: LogAnalysis) -> dict:
    """Timing of the online planner from a race log (benchmark):

    - replan latency [wall s]: from taking the state to taking the plan into use (p50/p95/max);
    - setpoint rate while a replan was running [Hz of simulated time]: setpoints stamped
      inside the windows from a plan's state time to the status that announced it;
    - end-to-end latency [wall s]: from a /clock message reaching the recorder to the
      setpoint it triggered in the planner reaching the recorder (one hop to the planner,
      the planner's work, one hop back); not for the first /clock instant, which the
      planner answers once it has started (its reference solved), not within the loop."""
    windows = [(r.planned_from_s, r.accepted_s) for r in a.replans
               if r.accepted_s > r.planned_from_s]
    t_sp = a.setpoints[:, 0] * 1e-9
    inside = sum(int(np.sum((t_sp >= lo) & (t_sp < hi))) for lo, hi in windows)
    busy = sum(hi - lo for lo, hi in windows)
    start = min(a.clock_wall_ns, default=None)
    e2e = np.array([(w - a.clock_wall_ns[s]) * 1e-9 for s, w in a.setpoints
                    if s in a.clock_wall_ns and s != start])
    lat = np.array(a.replan_latencies_s)
    span = (t_sp[-1] - t_sp[0]) if t_sp.size > 1 else 0.0
    return {"replans": int(lat.size), "replan_latency_s": percentiles(lat),
            "setpoint_rate_hz": (t_sp.size - 1) / span if span else None,
            "setpoint_rate_during_replans_hz": inside / busy if busy else None,
            "time_replanning_fraction": busy / span if span else None,
            "end_to_end_latency_s": percentiles(e2e), "end_to_end_samples": int(e2e.size)}


def prediction_error_degC(log: RaceLog, after_s: float = 0.0) -> dict[str, float | None]:
    """p95 per node [degC] of |what the plan in use predicted for now - the measured
    temperature| over the temperature messages stamped after ``after_s`` [simulated s]: the
    plan in use is the latest one the recorder had received (log time) by the message's
    stamp; its prediction is taken at the car's position then (track positions interpolated
    in time). Needs a log read with the lap length (plans decoded whole)."""
    positions = [r.item for r in log.of(topics.TRACK_POSITION)]
    plans = [(r.log_ns * 1e-9, r.item[1]) for r in log.of(topics.PLAN)]
    if not positions or not plans or plans[0][1] is None:
        return dict.fromkeys(NODE_NAMES)
    t_pos = np.array([p.stamp_s for p in positions])
    lap = plans[0][1].lap_length_m
    s_pos = np.unwrap(np.array([p.s_m for p in positions]) * (2 * np.pi / lap)) * (
        lap / (2 * np.pi))
    plan_t = np.array([t for t, _ in plans])
    errors = {n: [] for n in NODE_NAMES}
    readings = [r.item for r in log.records
                if r.topic.startswith(topics.MOTOR_TEMPERATURE_PREFIX)]
    readings = [t for t in readings if t.stamp_s > after_s and np.isfinite(t.degC)]
    if not readings:
        return dict.fromkeys(NODE_NAMES)
    stamps = np.array([t.stamp_s for t in readings])
    which = np.searchsorted(plan_t, stamps, side="right") - 1
    s_now = np.interp(stamps, t_pos, s_pos) % lap
    for k in np.unique(which[which >= 0]):
        pick = np.flatnonzero(which == k)
        predicted = plans[k][1].sample(s_now[pick])["theta_degC"]       # (6, len(pick))
        for j, i in enumerate(pick):
            node = readings[i].node
            errors[node].append(abs(predicted[NODE_NAMES.index(node), j] - readings[i].degC))
    return {n: float(np.percentile(e, 95)) if e else None for n, e in errors.items()}


def percentiles(x) -> dict | None:
    """{p50, p95, max} of a sample, None if it is empty."""
    x = np.asarray(x, dtype=float)
    if not x.size:
        return None
    return {"p50": float(np.percentile(x, 50)), "p95": float(np.percentile(x, 95)),
            "max": float(np.max(x))}


def series(log: RaceLog) -> dict[str, np.ndarray]:
    """Time series for plots [simulated s]: speed, setpoints, node temperatures (6, K)."""
    pos = [(p.stamp_s, p.v_mps, p.s_m) for p in (r.item for r in log.of(topics.TRACK_POSITION))]
    sp = [(stamp, c.v_mps, c.F_m_N, c.gamma) for stamp, c in
          (r.item for r in log.of(topics.SETPOINT))]
    temps = {n: [] for n in NODE_NAMES}
    for r in log.records:
        if r.topic.startswith(topics.MOTOR_TEMPERATURE_PREFIX):
            temps[r.item.node].append((r.item.stamp_s, r.item.degC))
    pos, sp = np.array(pos).reshape(-1, 3), np.array(sp).reshape(-1, 4)
    k = min(len(v) for v in temps.values())
    grid = np.array([t for t, _ in temps[NODE_NAMES[0]][:k]])
    return {"t_position": pos[:, 0], "v_mps": pos[:, 1], "s_m": pos[:, 2],
            "t_setpoint": sp[:, 0], "v_target_mps": sp[:, 1], "F_m_N": sp[:, 2],
            "gamma": sp[:, 3], "t_temperature": grid,
            "theta_degC": np.array([[temps[n][i][1] for i in range(k)] for n in NODE_NAMES])}


def thermal_telemetry(log: RaceLog, cfg):
    """The log's thermal telemetry (``core.log_fit.Telemetry``): the node temperatures on
    their own time grid, with the speed and the commanded force and ratio last received."""
    from lap_planner.core.log_fit import telemetry
    d = series(log)
    return telemetry(cfg, d["t_temperature"], d["theta_degC"], d["t_position"], d["v_mps"],
                     d["t_setpoint"], d["F_m_N"], d["gamma"])
