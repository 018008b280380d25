"""An explicit fault schedule: what the tests (and a user probing the supervision) inject into
a run, kept out of the product configuration.

A schedule is a YAML file, a list of faults, each with its ``kind``, the ROS time it starts
``at_s`` and how long it lasts ``duration_s`` (default 3 s):

    - {kind: nan_temperature, at_s: 12.0}          # simulator: the magnets read NaN
    - {kind: battery_stale, at_s: 24.0}            # simulator: the battery goes silent
    - {kind: position_jump, at_s: 36.0, jump_m: 150.0}   # simulator: position jumps back
    - {kind: solver_failure, at_s: 46.0}           # planner: replans that run in it fail

The ``simulator`` and the ``planner`` nodes read it from their ``fault_schedule`` parameter
(a path; empty: no faults), ``core.simulation.Simulation`` takes it as an argument.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from lap_planner.core.errors import ConfigError
from lap_planner.core.inputs import MAX_CONFIG_BYTES, load_yaml_file, show

KINDS = {"nan_temperature": "simulator", "battery_stale": "simulator",
         "position_jump": "simulator", "solver_failure": "planner"}
MAX_FAULTS = 1000
_FIELDS = ("kind", "at_s", "duration_s", "jump_m")


@dataclass(frozen=True)
class Fault:
    kind: str
    at_s: float
    duration_s: float = 3.0
    jump_m: float = 150.0          # position_jump: how far back the position jumps [m]

    def active(self, t_s: float) -> bool:
        return self.at_s <= t_s < self.at_s + self.duration_s


@dataclass(frozen=True)
class FaultSchedule:
    faults: tuple[Fault, ...] = ()

    def active(self, kind: str, t_s: float) -> Fault | None:
        """The fault of ``kind`` active at ``t_s`` [s], if any."""
        return next((f for f in self.faults if f.kind == kind and f.active(t_s)), None)

    def during(self, kind: str, start_s: float, end_s: float) -> Fault | None:
        """The fault of ``kind`` active at some time of [``start_s``, ``end_s``], if any."""
        return next((f for f in self.faults if f.kind == kind and f.at_s <= end_s
                     and start_s < f.at_s + f.duration_s), None)


def load_faults(path: str) -> FaultSchedule:
    """The schedule in the YAML file ``path`` (raises ConfigError naming the entry)."""
    data = load_yaml_file(path, MAX_CONFIG_BYTES, "fault schedule", ConfigError)
    if data is None:
        return FaultSchedule()
    if not isinstance(data, list) or len(data) > MAX_FAULTS:
        raise ConfigError(f"{path}: allowed: a list of at most {MAX_FAULTS} faults "
                          "({kind, at_s, duration_s, jump_m})")
    faults = []
    for i, entry in enumerate(data):
        where = f"{path}: fault {i}"
        if not isinstance(entry, dict) or set(entry) - set(_FIELDS) or "kind" not in entry \
                or "at_s" not in entry:
            raise ConfigError(f"{where} = {show(entry)}; allowed: a mapping with kind and "
                              "at_s, optionally duration_s and jump_m")
        if entry["kind"] not in KINDS:
            raise ConfigError(f"{where}: kind = {show(entry['kind'])}; allowed: "
                              + ", ".join(KINDS))
        values = {}
        for key in _FIELDS[1:]:
            if key not in entry:
                continue
            v = entry[key]
            ok = isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
            if not ok or v < 0 or (key == "jump_m" and v == 0):
                raise ConfigError(f"{where}: {key} = {show(v)}; allowed: a finite number "
                                  + ("> 0" if key == "jump_m" else ">= 0"))
            values[key] = float(v)
        faults.append(Fault(kind=entry["kind"], **values))
    return FaultSchedule(tuple(faults))


def dump_faults(schedule: FaultSchedule) -> list[dict]:
    """The schedule as the YAML file's list."""
    return [{"kind": f.kind, "at_s": f.at_s, "duration_s": f.duration_s, "jump_m": f.jump_m}
            for f in schedule.faults]
