"""Design sweeps (``lap-planner sweep``): points over dotted config keys, one Algorithm 1 solve
per point, and the Pareto fronts of the results. Pure: where the points are solved (processes
on this machine, a Dask cluster) is ``lap_planner.sweep``'s.

An axis is a config key with its values, ``KEY=V1,V2,...`` or ``KEY=A:B:N`` (N values from A
to B). A grid design takes every combination of the axes' values; a random design takes N
points, each key uniform in [A, B] (for A:B:N) or one of its listed values. A point's solve
never raises: a point that fails gives a row with its status (the error's class) and reason.
"""

from __future__ import annotations

import itertools
import math
import time
from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import numpy as np

from lap_planner.core.errors import ConfigError, LapPlannerError, one_line
from lap_planner.core.params import NODE_NAMES, Config, with_overrides

MAX_POINTS = 100_000
MAX_AXES = 16
MAX_VALUES = 10_000

RESULT_FIELDS = ("lap_time_s", "energy_used_J", "gear_ratio",
                 *(f"max_temperature_degC.{n}" for n in NODE_NAMES),
                 "limiting_node", "converged", "iterations", "nlp_status", "status", "reason",
                 "solve_time_s")


@dataclass(frozen=True)
class Axis:
    """A swept config key: listed ``values``, or a ``span`` (A, B, N) of N values from A to B
    (the span a random design draws from)."""

    key: str
    values: tuple
    span: tuple[float, float, int] | None = None


BOOLEANS = {"true": True, "false": False, "True": True, "False": False}


def parse_value(text: str):
    """A value as written on the command line or in results.csv: a whole number, a number,
    true/false (as the config file spells them, or True/False as results.csv does), or a
    name (transmission.type=fgt,cvt)."""
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            continue
    return BOOLEANS.get(text, text)


def _value(text: str, where: str):
    text = text.strip()
    if not text:
        raise ConfigError(f"{where}: an empty value; allowed: numbers or names, comma separated")
    value = parse_value(text)
    if isinstance(value, float) and not math.isfinite(value):
        raise ConfigError(f"{where}: value {text!r}; allowed: a finite number")
    return value


def parse_axis(text: str) -> Axis:
    """``KEY=V1,V2,...`` or ``KEY=A:B:N`` -> Axis (ConfigError naming the option otherwise)."""
    where = f"--set {text}"
    key, sep, rest = text.partition("=")
    key = key.strip()
    if not sep or not key or not rest.strip():
        raise ConfigError(f"{where}: allowed: KEY=V1,V2,... or KEY=A:B:N with KEY a dotted "
                          "config name (battery.energy_budget_J=3e7,4e7)")
    if ":" in rest:
        parts = rest.split(":")
        try:
            low, high, n = float(parts[0]), float(parts[1]), int(parts[2])
        except (ValueError, IndexError):
            raise ConfigError(f"{where}: a span is A:B:N (numbers A, B and a whole N >= 2)"
                              ) from None
        if len(parts) != 3 or not (math.isfinite(low) and math.isfinite(high)) \
                or not 2 <= n <= MAX_VALUES or high <= low:
            raise ConfigError(f"{where}: a span is A:B:N with A < B finite and N from 2 to "
                              f"{MAX_VALUES}")
        return Axis(key, tuple(float(v) for v in np.linspace(low, high, n)), (low, high, n))
    values = tuple(_value(v, where) for v in rest.split(","))
    if len(values) > MAX_VALUES or len(set(values)) != len(values):
        raise ConfigError(f"{where}: {len(values)} values; allowed: 1 to {MAX_VALUES}, "
                          "each once")
    return Axis(key, values)


def check_axes(cfg: Config, axes: list[Axis]) -> None:
    """Every key a config key and every value one it allows (alone: a combination of values
    that the config refuses is a failed point, not a failed sweep)."""
    if not axes or len(axes) > MAX_AXES:
        raise ConfigError(f"--set: {len(axes)} keys; allowed: 1 to {MAX_AXES}")
    keys = [a.key for a in axes]
    if len(set(keys)) != len(keys):
        raise ConfigError(f"--set: a key given twice ({', '.join(sorted(keys))})")
    for axis in axes:
        for value in axis.values:
            with_overrides(cfg, {axis.key: value}, source=f"--set {axis.key}")


def grid(axes: list[Axis]) -> list[dict[str, Any]]:
    n = math.prod(len(a.values) for a in axes)
    if n > MAX_POINTS:
        raise ConfigError(f"--set: {n} points; allowed: at most {MAX_POINTS}")
    return [dict(zip((a.key for a in axes), combo))
            for combo in itertools.product(*(a.values for a in axes))]


def random_design(axes: list[Axis], n: int, seed: int) -> list[dict[str, Any]]:
    """``n`` points: each key uniform over its span, or one of its values (seeded)."""
    if not 1 <= n <= MAX_POINTS:
        raise ConfigError(f"--random {n}; allowed: 1 to {MAX_POINTS}")
    rng = np.random.default_rng(seed)
    points = []
    for _ in range(n):
        point = {}
        for a in axes:
            if a.span is not None:
                point[a.key] = float(rng.uniform(a.span[0], a.span[1]))
            else:
                point[a.key] = a.values[int(rng.integers(len(a.values)))]
        points.append(point)
    return points


def point_id(point: dict[str, Any]) -> tuple[str, ...]:
    """What identifies a point in a results file (its values as written there)."""
    return tuple(format_value(v) for v in point.values())


def format_value(value) -> str:
    return repr(value) if isinstance(value, float) else str(value)


@lru_cache(maxsize=8)
def _track(name: str, ds_m: float, smoothing_m: float):
    from lap_planner.core.track import load_track
    return load_track(name, ds_m, smoothing_m)


def solve_point(cfg: Config, point: dict[str, Any], thermal: str, nlp: bool = False
                ) -> dict[str, Any]:
    """One point: ``cfg`` with the point's overrides, Algorithm 1 in the ``thermal`` scenario
    (then Problem 1 from it with ``nlp``: the row is the NLP's where IPOPT converged,
    ``nlp_status`` its word); a row of RESULT_FIELDS (never raises for a point the model
    cannot solve)."""
    from lap_planner.core.models.scenario import SCENARIOS
    from lap_planner.core.scp import refine_with_nlp, solve_lap
    t0 = time.perf_counter()
    row: dict[str, Any] = dict.fromkeys(RESULT_FIELDS, "")
    try:
        c = with_overrides(cfg, point, source="--set")
        track = _track(c.track.name, c.track.ds_m, c.track.curvature_smoothing_m)
        convex = solve_lap(track, c, SCENARIOS[thermal])
        lap = convex
        if nlp:
            refined = refine_with_nlp(track, c, convex)
            row["nlp_status"] = refined.nlp.return_status
            lap = refined.lap or convex
        sol = lap.solution
        row.update(lap_time_s=sol.lap_time_s, energy_used_J=sol.energy_used_J,
                   gear_ratio=sol.design_ratio, limiting_node=lap.limiting_node(c) or "",
                   converged=convex.converged, iterations=len(convex.history), status="ok")
        row.update({f"max_temperature_degC.{n}": t
                    for n, t in lap.max_temperature_degC.items()})
    except LapPlannerError as exc:
        row.update(status=type(exc).__name__, reason=one_line(exc, 300))
    except Exception as exc:                 # a bug: recorded with the point, the sweep goes on
        row.update(status=type(exc).__name__, reason=one_line(exc, 300))
    row["solve_time_s"] = time.perf_counter() - t0
    return row


def pareto(costs: np.ndarray, rtol: float = 1e-6) -> np.ndarray:
    """Mask of the rows of ``costs`` (M, K), to be minimised, that no other row dominates (no
    worse in every column and better in one, costs within ``rtol`` counting as equal: a
    budget used to the last joule by two designs); non-finite rows are not in it."""
    costs = np.asarray(costs, dtype=float)
    ok = np.all(np.isfinite(costs), axis=1)
    front = np.zeros(len(costs), dtype=bool)
    idx = np.flatnonzero(ok)
    other = costs[idx]
    for i in idx:
        tol = rtol * np.abs(costs[i])
        dominated = np.all(other <= costs[i] + tol, axis=1) & \
            np.any(other < costs[i] - tol, axis=1)
        front[i] = not np.any(dominated)
    return front


def column(rows: list[dict], field: str) -> np.ndarray:
    """``field`` of every row as numbers, NaN where the point failed."""
    return np.array([float(r[field]) if r.get("status") == "ok" and r.get(field) != ""
                     else np.nan for r in rows])


def hottest(rows: list[dict]) -> np.ndarray:
    """The hottest node's peak temperature [degC] of every row, NaN where the point failed."""
    return np.max(np.vstack([column(rows, f"max_temperature_degC.{n}") for n in NODE_NAMES]),
                  axis=0)


def fronts(rows: list[dict]) -> dict[str, np.ndarray]:
    """The Pareto fronts of lap time against energy used and against the hottest node."""
    lap = column(rows, "lap_time_s")
    return {"energy": pareto(np.column_stack([lap, column(rows, "energy_used_J")])),
            "temperature": pareto(np.column_stack([lap, hottest(rows)]))}

