"""Race control's neutralisations (race strategy issue, item 5): a speed cap over the whole
lap or a stretch of it (a safety car, a full course yellow, a slow zone), and a schedule of
them that the simulator replays.

A schedule is a YAML file, a list of neutralisations, each from ``at_s`` to ``until_s`` (ROS
time [s]) with a cap ``cap_mps`` [m/s] (or ``cap_kph``) from ``start_m`` to ``end_m`` along
the lap (default: all of it):

    - {at_s: 40.0, until_s: 90.0, cap_kph: 80}                  # full course yellow
    - {at_s: 150.0, until_s: 170.0, cap_kph: 60, start_m: 1200, end_m: 1800}   # slow zone

The ``simulator`` node reads it from its ``race_control_schedule`` parameter (``lap-planner
race --race-control FILE``) and publishes the cap in force on /race_control/speed_cap; the
planner re-plans on every change.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from lap_planner.core.errors import ConfigError
from lap_planner.core.inputs import MAX_CONFIG_BYTES, load_yaml_file, show

MIN_CAP_MPS = 5.0          # slower is a stopped race (a red flag), not a neutralisation
MAX_NEUTRALISATIONS = 1000
_FIELDS = ("at_s", "until_s", "cap_mps", "cap_kph", "start_m", "end_m")


@dataclass(frozen=True)
class SpeedCap:
    """v <= ``cap_mps`` [m/s] from ``start_m`` to ``end_m`` [m] along the lap (inf: to the
    line)."""

    cap_mps: float
    start_m: float = 0.0
    end_m: float = math.inf

    def covers(self, s_m) -> np.ndarray:
        """Whether lap position(s) ``s_m`` [m] are under the cap."""
        s = np.asarray(s_m, dtype=float)
        return (s >= self.start_m) & (s < self.end_m)

    def on(self, s_m) -> np.ndarray:
        """The cap at lap positions ``s_m`` [m] (inf where it does not apply)."""
        return np.where(self.covers(s_m), self.cap_mps, np.inf)

    def problem(self, top_speed_mps: float, lap_length_m: float) -> str | None:
        """Why this cap is not one to obey (None if it is)."""
        values = (self.cap_mps, self.start_m, self.end_m)
        if any(math.isnan(v) for v in values) or not math.isfinite(self.cap_mps):
            return "a number is not finite"
        if not MIN_CAP_MPS <= self.cap_mps <= top_speed_mps:
            return (f"cap {self.cap_mps:g} m/s; allowed: {MIN_CAP_MPS:g} to the car's top "
                    f"speed {top_speed_mps:g} m/s")
        if not 0.0 <= self.start_m < min(self.end_m, lap_length_m):
            return (f"stretch {self.start_m:g} to {self.end_m:g} m; allowed: 0 <= start < end, "
                    f"start within the {lap_length_m:.0f} m lap")
        return None


def cap_text(cap: SpeedCap | None) -> str:
    """``cap`` exactly, as a status value ("" for none; ``parse_cap`` reads it back)."""
    return "" if cap is None else ",".join(repr(float(v)) for v in
                                           (cap.cap_mps, cap.start_m, cap.end_m))


def parse_cap(text: str) -> SpeedCap | None:
    """The cap ``cap_text`` wrote (ValueError if ``text`` is not one)."""
    if not text:
        return None
    values = [float(v) for v in text.split(",")]
    if len(values) != 3:
        raise ValueError(f"speed cap {text!r}: allowed: cap_mps,start_m,end_m")
    return SpeedCap(*values)


@dataclass(frozen=True)
class Neutralisation:
    """A speed cap in force from ``at_s`` to ``until_s`` [s]."""

    at_s: float
    until_s: float
    cap: SpeedCap


@dataclass(frozen=True)
class RaceControlSchedule:
    neutralisations: tuple[Neutralisation, ...] = ()

    def cap_at(self, t_s: float) -> SpeedCap | None:
        """The cap in force at ``t_s`` (the first one listed, if they overlap), or None."""
        return next((n.cap for n in self.neutralisations if n.at_s <= t_s < n.until_s), None)


def load_race_control(path: str, top_speed_mps: float) -> RaceControlSchedule:
    """The schedule in the YAML file ``path`` (raises ConfigError naming the entry)."""
    data = load_yaml_file(path, MAX_CONFIG_BYTES, "race control schedule", ConfigError)
    if data is None:
        return RaceControlSchedule()
    if not isinstance(data, list) or len(data) > MAX_NEUTRALISATIONS:
        raise ConfigError(f"{path}: allowed: a list of at most {MAX_NEUTRALISATIONS} "
                          "neutralisations ({at_s, until_s, cap_kph or cap_mps, start_m, "
                          "end_m})")
    out = []
    for i, entry in enumerate(data):
        where = f"{path}: neutralisation {i}"
        if (not isinstance(entry, dict) or set(entry) - set(_FIELDS)
                or not {"at_s", "until_s"} <= set(entry)
                or len({"cap_mps", "cap_kph"} & set(entry)) != 1):
            raise ConfigError(f"{where} = {show(entry)}; allowed: a mapping with at_s, "
                              "until_s and one of cap_kph, cap_mps, optionally start_m and "
                              "end_m")
        values = {}
        for key in _FIELDS:
            if key not in entry:
                continue
            v = entry[key]
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) \
                    or v < 0:
                raise ConfigError(f"{where}: {key} = {show(v)}; allowed: a finite number >= 0")
            values[key] = float(v)
        if values["until_s"] <= values["at_s"]:
            raise ConfigError(f"{where}: until_s = {values['until_s']:g}; allowed: after at_s "
                              f"= {values['at_s']:g}")
        cap = SpeedCap(values.get("cap_mps", values.get("cap_kph", 0.0) / 3.6),
                       values.get("start_m", 0.0), values.get("end_m", math.inf))
        why = cap.problem(top_speed_mps, math.inf)
        if why:
            raise ConfigError(f"{where}: {why}")
        out.append(Neutralisation(values["at_s"], values["until_s"], cap))
    return RaceControlSchedule(tuple(out))
