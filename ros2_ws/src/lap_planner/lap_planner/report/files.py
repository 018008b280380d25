"""The result files of ``lap-planner solve`` (the contract of the README's command-line
reference): ``summary.json``, ``profile.csv`` and ``plot.png``, written atomically."""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import os
from pathlib import Path
from typing import Any

import numpy as np

from lap_planner.core.models.thermal import limits_degC, margins_degC
from lap_planner.core.models.transmission import transmission
from lap_planner.core.params import NODE_NAMES, Config, to_mapping
from lap_planner.core.scp import LapResult, Refined
from lap_planner.core.track import Track
from lap_planner.report.plots import plot_frontier, write_plot

NODES = NODE_NAMES
PROFILE_COLUMNS = ("s_m", "t_s", "v_mps", "v_max_mps", "F_m_N", "gamma", "omega_m_radps",
                   "P_m_W", "P_b_W", "E_b_J") + tuple(f"T_{n}_degC" for n in NODES) + (
                   "dtdP_s_per_kWm", "dtdvmax_s_per_mpsm")


def summary(result: LapResult, track: Track, cfg: Config) -> dict[str, Any]:
    """The content of summary.json."""
    sol = result.solution
    ratio_key = transmission(cfg).summary_key
    return {
        "lap_time_s": sol.lap_time_s,
        "converged": result.converged,
        "iterations": len(result.history),
        "solve_time_s": result.wall_time_s,
        "transmission": cfg.transmission.type,
        ratio_key: sol.design_ratio,
        "thermal": result.thermal.name,
        "energy_budget_J": cfg.battery.energy_budget_J,
        "energy_used_J": sol.energy_used_J,
        "max_temperature_degC": result.max_temperature_degC,
        "limiting_node": result.limiting_node(cfg),
        "thermal_margin_degC": dict(zip(NODES, map(float, margins_degC(cfg.thermal)))),
        "track": {"name": track.name, "length_m": track.length_m, "n_points": track.n_points,
                  "ds_m": float(track.cell_m.min()), "ds_max_m": float(track.cell_m.max()),
                  "grid": "uniform" if track.uniform else "non-uniform"},
        "history": [dataclasses.asdict(h) for h in result.history],
        "sensitivities": sensitivities_block(result.solution.sensitivities,
                                             "problem2" if not result.thermal.constrained
                                             else "problem3"),
        "config": to_mapping(cfg),
    }


def sensitivities_block(sens, source: str) -> dict[str, Any] | None:
    """The ``sensitivities`` of summary.json: d lap time / d energy budget [s/MJ] and d lap
    time / d node limit [s/K] from the duals of the solve named by ``source``."""
    if sens is None:
        return None
    return {"energy_s_per_MJ": float(sens.energy_s_per_MJ),
            "limit_s_per_K": dict(zip(NODES, map(float, sens.limit_s_per_K))),
            "source": source}


def profile_columns(result: LapResult) -> dict[str, np.ndarray]:
    """One array per column of profile.csv, shape (N,); temperatures re-simulated."""
    p = result.solution.profile
    cols = {"s_m": p.s_m, "t_s": p.t_s, "v_mps": p.v_mps, "v_max_mps": p.v_max_mps,
            "F_m_N": p.F_m_N, "gamma": p.gamma, "omega_m_radps": p.omega_m_radps,
            "P_m_W": p.P_m_W, "P_b_W": p.P_b_W, "E_b_J": p.E_b_J}
    for i, n in enumerate(NODES):
        cols[f"T_{n}_degC"] = result.temperatures_degC[i, :-1]
    return {**cols, **position_prices(result.solution.sensitivities, p.s_m.size)}


def position_prices(sens, n: int) -> dict[str, np.ndarray]:
    """The per-position sensitivities of profile.csv (NaN where the solve has none)."""
    def col(values):
        return np.full(n, np.nan) if values is None else np.asarray(values, dtype=float)
    return {"dtdP_s_per_kWm": col(None if sens is None else sens.power_s_per_kWm),
            "dtdvmax_s_per_mpsm": col(None if sens is None else sens.vmax_s_per_mpsm)}


def nlp_block(refined: Refined) -> dict[str, Any]:
    """The ``nlp`` block of summary.json: what Problem 1 did after Algorithm 1."""
    r = refined.nlp
    return {"status": r.status, "return_status": r.return_status, "iterations": r.iterations,
            "lap_time_s": r.lap_time_s, "solve_time_s": r.solve_time_s,
            "setup_time_s": r.setup_time_s, "max_dv_mps": r.max_dv_mps,
            "max_constraint_violation": r.max_violation,
            "lap_time_gain_s": refined.convex.solution.lap_time_s - r.lap_time_s,
            "used": refined.lap is not None}


def write_all(out: Path, result: LapResult, track: Track, cfg: Config,
              refined: Refined | None = None, extra: dict | None = None) -> dict[str, Any]:
    """summary.json, profile.csv and plot.png in ``out``; returns the summary. With
    ``refined`` (``--nlp``) the summary gains an ``nlp`` block and the plot the NLP speed;
    the top-level fields and profile.csv stay Algorithm 1's but for ``sensitivities``, which
    are then Problem 1's (Problem 3's duals hold vbar and its time steps fixed). ``extra``:
    more top-level fields (``margin_cost_s``)."""
    data = {**summary(result, track, cfg), **(extra or {})}
    cols = profile_columns(result)
    if refined is not None:
        data["nlp"] = nlp_block(refined)
        if refined.lap is not None:      # Problem 1's multipliers: the speed free, exact
            sens = refined.lap.solution.sensitivities
            data["sensitivities"] = sensitivities_block(sens, "problem1")
            cols.update(position_prices(sens, len(cols["s_m"])))
    write_summary(out / "summary.json", data)
    write_profile(out / "profile.csv", cols)
    sol = result.solution
    ratio = transmission(cfg).symbol
    title = (f"{track.name}, {cfg.transmission.type.upper()}, thermal {result.thermal}: "
             f"lap {sol.lap_time_s:.3f} s, {ratio} = {sol.design_ratio:.3f}, energy "
             f"{sol.energy_used_J / 1e6:.2f}/{cfg.battery.energy_budget_J / 1e6:g} MJ, "
             f"limiting {data['limiting_node'] or 'none'}")
    extra = None
    if refined is not None and refined.lap is not None:
        extra = ("v, Problem 1 (NLP)", refined.lap.solution.profile.v_mps)
    write_plot(out / "plot.png", cols, title, dict(zip(NODES, limits_degC(cfg.thermal))),
               extra_speed=extra)
    return data


def node_values(values) -> dict[str, float]:
    return dict(zip(NODES, map(float, values)))


def stint_summary(result, cfg: Config) -> dict[str, Any]:
    """The content of a stint's summary.json (``core.stint.StintResult``)."""
    sol, lap = result.lap.solution, result.lap
    budget = result.allotment.budgets_J
    per_lap = len(budget) == len(result.laps)
    return {
        "total_time_s": result.total_time_s,
        "converged": result.converged,
        "solve_time_s": result.wall_time_s,
        "method": result.method,
        "laps": [{"lap": k, "lap_time_s": x.lap_time_s, "energy_used_J": x.energy_used_J,
                  "start_temperature_degC": node_values(x.start_temperature_degC),
                  "end_temperature_degC": node_values(x.end_temperature_degC),
                  "max_temperature_degC": node_values(x.max_temperature_degC)}
                 for k, x in enumerate(result.laps, start=1)],
        "transmission": cfg.transmission.type,
        transmission(cfg).summary_key: sol.design_ratio,
        "energy_budget_J": cfg.battery.energy_budget_J if per_lap else None,
        "stint_energy_budget_J": None if per_lap else budget[0],
        "energy_used_J": float(sum(x.energy_used_J for x in result.laps)),
        "start_temperature_degC": node_values(lap.temperatures_degC[:, 0]),
        "max_temperature_degC": lap.max_temperature_degC,
        "limit_degC": node_values(limits_degC(cfg.thermal)),
        "thermal_margin_degC": node_values(margins_degC(cfg.thermal)),
        "track": {"name": cfg.track.name, "length_m": result.track.length_m / len(result.laps),
                  "n_points": result.lap_nodes, "ds_m": float(result.track.cell_m.min()),
                  "stint_length_m": result.track.length_m},
        "solves": [dataclasses.asdict(s) for s in result.solves],
        "history": [dataclasses.asdict(h) for h in lap.history],
        "config": to_mapping(cfg),
    }


STINT_COLUMNS = ("lap",) + PROFILE_COLUMNS


def write_stint(out: Path, result, cfg: Config, neutralisation: dict | None = None
                ) -> dict[str, Any]:
    """A stint's summary.json (with a ``neutralisation`` block if given), profile.csv
    (``STINT_COLUMNS``: profile.csv's over the whole stint, ``s_m`` from the start of the
    stint, with the lap of each row) and plot.png."""
    data = stint_summary(result, cfg)
    if neutralisation is not None:
        data["neutralisation"] = neutralisation
    cols = {**profile_columns(result.lap), "lap": result.lap_index}
    write_summary(out / "summary.json", data)
    write_profile(out / "profile.csv", cols, STINT_COLUMNS)
    times = ", ".join(f"{x.lap_time_s:.2f}" for x in result.laps)
    title = (f"{cfg.track.name}, {len(result.laps)} laps ({result.method}), "
             f"{cfg.transmission.type.upper()}: {result.total_time_s:.2f} s (laps {times} s)")
    write_plot(out / "plot.png", cols, title, dict(zip(NODES, limits_degC(cfg.thermal))),
               boundaries_m=result.track.s_m[::result.lap_nodes][1:])
    return data


NEUTRALISATION_COLUMNS = ("neutralised_lap", "lap", "lap_time_s", "planned_lap_time_s",
                          "energy_used_J", "planned_energy_used_J") + tuple(
    f"end_T_{n}_degC" for n in NODES) + ("stint_time_s", "time_lost_s")


def neutralisation_block(planned, cases, cap_mps: float) -> dict[str, Any]:
    """The ``neutralisation`` block of a stint's summary.json: per neutralised lap k, the
    stint's new time and the new targets of laps k to N (``core.stint.neutralisation_table``)."""
    return {"cap_mps": cap_mps, "cases": [{
        "lap": c.lap, "stint_time_s": c.total_time_s,
        "time_lost_s": c.total_time_s - planned.total_time_s,
        "energy_after_J": float(sum(x.energy_used_J for x in c.stint.laps[1:])),
        "planned_energy_after_J": float(sum(x.energy_used_J for x in planned.laps[c.lap:])),
        "laps": [{"lap": c.lap + j, "lap_time_s": x.lap_time_s,
                  "energy_used_J": x.energy_used_J,
                  "end_temperature_degC": node_values(x.end_temperature_degC)}
                 for j, x in enumerate(c.stint.laps)]} for c in cases]}


def write_neutralisation(out: Path, planned, cases) -> None:
    """``neutralisation.csv``: one row per neutralised lap and lap from it on
    (``NEUTRALISATION_COLUMNS``), the planned stint's lap beside the re-planned one."""
    def write(fh):
        w = csv.writer(fh)
        w.writerow(NEUTRALISATION_COLUMNS)
        for c in cases:
            for j, x in enumerate(c.stint.laps):
                before = planned.laps[c.lap - 1 + j]
                w.writerow([c.lap, c.lap + j, f"{x.lap_time_s:.6f}",
                            f"{before.lap_time_s:.6f}", f"{x.energy_used_J:.1f}",
                            f"{before.energy_used_J:.1f}"]
                           + [f"{t:.3f}" for t in x.end_temperature_degC]
                           + [f"{c.total_time_s:.6f}",
                              f"{c.total_time_s - planned.total_time_s:.6f}"])
    _atomic_write(out / "neutralisation.csv", write)


def _atomic_write(path: Path, write) -> None:
    """Write to a temporary file and rename it, so a crash never leaves half a file."""
    tmp = path.with_name(f".{path.name}.tmp")
    with tmp.open("w", newline="") as fh:
        write(fh)
    os.replace(tmp, path)


def _json_default(obj):
    if isinstance(obj, (np.floating, np.integer)):
        return obj.item()
    raise TypeError(type(obj).__name__)


def write_summary(path: Path, data: dict[str, Any]) -> None:
    def clean(x):
        if isinstance(x, float) and not math.isfinite(x):
            return None
        if isinstance(x, dict):
            return {k: clean(v) for k, v in x.items()}
        if isinstance(x, list):
            return [clean(v) for v in x]
        return x
    _atomic_write(path, lambda fh: json.dump(clean(data), fh, indent=2, default=_json_default))


def write_profile(path: Path, cols: dict[str, np.ndarray],
                  columns: tuple[str, ...] = PROFILE_COLUMNS) -> None:
    def write(fh):
        w = csv.writer(fh)
        w.writerow(columns)
        table = np.column_stack([cols[c] for c in columns])
        for row in table:
            w.writerow([f"{x:.9g}" for x in row])
    _atomic_write(path, write)


def read_profile(path: Path) -> dict[str, np.ndarray]:
    """Read a profile.csv back (columns as float arrays; 'nan' cells are NaN)."""
    with path.open(newline="") as fh:
        rows = list(csv.reader(fh))
    header, body = rows[0], np.array(rows[1:], dtype=float)
    return {name: body[:, i] for i, name in enumerate(header)}


FRONTIER_FIELDS = ("value", "lap_time_s", "price", "status", "energy_used_J", "source",
                   "iterations", "reason")


def frontier_columns(axis) -> tuple[str, ...]:
    """The columns of frontier.csv: ``FRONTIER_FIELDS`` with the axis' names for the value
    and its price."""
    names = {"value": axis.column, "price": axis.price_column}
    return tuple(names.get(f, f) for f in FRONTIER_FIELDS)


def write_frontier(out: Path, points, axis, title: str) -> None:
    """``frontier.csv`` (one row per value, ``frontier_columns``; empty cells where a point
    has no lap) and ``frontier.png``."""
    def write(fh):
        w = csv.writer(fh)
        w.writerow(frontier_columns(axis))
        for p in points:
            w.writerow(["" if getattr(p, c) is None else getattr(p, c)
                        for c in FRONTIER_FIELDS])
    _atomic_write(out / "frontier.csv", write)
    plot_frontier(out / "frontier.png", points, axis, title)
