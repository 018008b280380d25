"""Writers of the result files of ``lap-planner solve`` (DESIGN.md section 3):
``summary.json``, ``profile.csv`` and ``plot.png``."""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import os
from pathlib import Path
from typing import Any

import numpy as np

from lap_planner.core.models.thermal import limits_degC
from lap_planner.core.models.transmission import transmission
from lap_planner.core.params import NODE_NAMES, Config, to_mapping
from lap_planner.core.scp import LapResult, Refined
from lap_planner.core.track import Track

NODES = NODE_NAMES
PROFILE_COLUMNS = ("s_m", "t_s", "v_mps", "v_max_mps", "F_m_N", "gamma", "omega_m_radps",
                   "P_m_W", "P_b_W", "E_b_J") + tuple(f"T_{n}_degC" for n in NODES)


def summary(result: LapResult, track: Track, cfg: Config) -> dict[str, Any]:
    """The content of summary.json (DESIGN.md section 3)."""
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
        "track": {"name": track.name, "length_m": track.length_m, "n_points": track.n_points,
                  "ds_m": track.ds_m},
        "history": [dataclasses.asdict(h) for h in result.history],
        "config": to_mapping(cfg),
    }


def profile_columns(result: LapResult) -> dict[str, np.ndarray]:
    """One array per column of profile.csv, shape (N,); temperatures re-simulated."""
    p = result.solution.profile
    cols = {"s_m": p.s_m, "t_s": p.t_s, "v_mps": p.v_mps, "v_max_mps": p.v_max_mps,
            "F_m_N": p.F_m_N, "gamma": p.gamma, "omega_m_radps": p.omega_m_radps,
            "P_m_W": p.P_m_W, "P_b_W": p.P_b_W, "E_b_J": p.E_b_J}
    for i, n in enumerate(NODES):
        cols[f"T_{n}_degC"] = result.temperatures_degC[i, :-1]
    return cols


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
              refined: Refined | None = None) -> dict[str, Any]:
    """summary.json, profile.csv and plot.png in ``out``; returns the summary. With
    ``refined`` (``--nlp``) the summary gains an ``nlp`` block and the plot the NLP speed;
    the top-level fields and profile.csv stay Algorithm 1's."""
    data = summary(result, track, cfg)
    if refined is not None:
        data["nlp"] = nlp_block(refined)
    cols = profile_columns(result)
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


def write_profile(path: Path, cols: dict[str, np.ndarray]) -> None:
    def write(fh):
        w = csv.writer(fh)
        w.writerow(PROFILE_COLUMNS)
        table = np.column_stack([cols[c] for c in PROFILE_COLUMNS])
        for row in table:
            w.writerow([f"{x:.9g}" for x in row])
    _atomic_write(path, write)


def read_profile(path: Path) -> dict[str, np.ndarray]:
    """Read a profile.csv back (columns as float arrays; 'nan' cells are NaN)."""
    with path.open(newline="") as fh:
        rows = list(csv.reader(fh))
    header, body = rows[0], np.array(rows[1:], dtype=float)
    return {name: body[:, i] for i, name in enumerate(header)}


def write_plot(path: Path, cols: dict[str, np.ndarray], title: str,
               limits_degC: dict[str, float] | None = None,
               extra_speed: tuple[str, np.ndarray] | None = None) -> None:
    """Speed and v_max, motor and battery power, battery energy (and node temperatures when
    they are known) over the lap position."""
    plt = pyplot_agg()
    s_km = cols["s_m"] / 1e3
    have_t = not np.all(np.isnan(cols["T_sf_degC"]))
    rows = 4 if have_t else 3
    fig, ax = plt.subplots(rows, 1, figsize=(11, 2.4 * rows + 0.6), sharex=True)
    ax[0].plot(s_km, cols["v_max_mps"] * 3.6, color="0.6", lw=1, label="v_max")
    ax[0].plot(s_km, cols["v_mps"] * 3.6, color="C0", lw=1.4, label="v")
    if extra_speed is not None:
        ax[0].plot(s_km, extra_speed[1] * 3.6, color="C3", lw=0.9, ls="--",
                   label=extra_speed[0])
    ax[0].set_ylabel("speed [km/h]")
    ax[0].legend(loc="lower right", fontsize=8)
    ax[0].set_title(title, fontsize=10)
    ax[1].plot(s_km, cols["P_m_W"] / 1e3, color="C1", lw=1.2, label="motor P_m")
    ax[1].plot(s_km, cols["P_b_W"] / 1e3, color="C3", lw=0.8, alpha=0.8, label="battery P_b")
    ax[1].axhline(0, color="k", lw=0.5)
    ax[1].set_ylabel("power [kW]")
    ax[1].legend(loc="lower right", fontsize=8)
    ax[2].plot(s_km, cols["E_b_J"] / 1e6, color="C2", lw=1.4)
    ax[2].set_ylabel("battery energy [MJ]")
    if have_t:
        for i, n in enumerate(NODES):
            ax[3].plot(s_km, cols[f"T_{n}_degC"], color=f"C{i}", lw=1.2, label=n)
            if limits_degC:
                ax[3].axhline(limits_degC[n], color=f"C{i}", lw=0.8, ls="--")
        ax[3].set_ylabel("temperature [degC]")
        ax[3].legend(loc="lower right", fontsize=8, ncol=6)
    ax[-1].set_xlabel("track position s [km]")
    save_figure(fig, ax, path)


def pyplot_agg():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def save_figure(fig, axes, path: Path, dpi: int = 110) -> None:
    """Grid on every axis, tight layout, write atomically, close."""
    for a in np.ravel(axes):
        a.grid(alpha=0.3)
    fig.tight_layout()
    tmp = path.with_name(f".{path.stem}.tmp{path.suffix}")
    fig.savefig(tmp, dpi=dpi)
    fig.clf()
    import matplotlib.pyplot as plt
    plt.close(fig)
    os.replace(tmp, path)


def plot_identification(path: Path, trace, q, network) -> None:
    """Fitted against plant losses per node (thesis Fig. 20) and the network's temperatures
    against the plant's (Fig. 21)."""
    from lap_planner.core.models import motor
    from lap_planner.core.models import thermal as tn
    plt = pyplot_agg()
    fig, ax = plt.subplots(3, 3, figsize=(12, 10))
    cyc = trace.cycle
    for i, n in enumerate(NODES):
        x = motor.features(n, cyc.omega_radps, trace.p_m_W, trace.theta_degC[i])
        fit = np.einsum("in,ij,jn->n", x, q[n], x)
        a = ax.flat[i]
        a.plot(trace.losses_W[i], fit, ".", ms=2)
        top = max(trace.losses_W[i].max(), fit.max(), 1.0)
        a.plot([0, top], [0, top], "k-", lw=0.6)
        a.set_title(f"{n}: fitted vs plant loss [W]", fontsize=9)
    dt = np.diff(cyc.t_s, append=cyc.t_s[-1] + (cyc.t_s[-1] - cyc.t_s[-2]))
    sim = tn.simulate(network, 1.0, 1.0 / dt, cyc.omega_radps, trace.p_m_W,
                      trace.theta_degC[:, 0])[:, :-1]
    a = ax.flat[6]
    for i, n in enumerate(NODES):
        a.plot(cyc.t_s, trace.theta_degC[i], color=f"C{i}", lw=1.0, label=n)
        a.plot(cyc.t_s, sim[i], color=f"C{i}", lw=0.8, ls="--")
    a.set_title("temperatures: plant (solid), identified network (dashed)", fontsize=9)
    a.legend(fontsize=7, ncol=3)
    a.set_xlabel("t [s]")
    ax.flat[7].plot(cyc.t_s, cyc.torque_Nm, lw=0.8)
    ax.flat[7].set_title("duty cycle: torque per motor [N*m]", fontsize=9)
    ax.flat[8].plot(cyc.t_s, cyc.omega_radps, lw=0.8)
    ax.flat[8].set_title("duty cycle: motor speed [rad/s]", fontsize=9)
    save_figure(fig, ax, path, dpi=100)


def plot_validation(path: Path, lap: LapResult, plant_t, run, cfg: Config, title: str) -> None:
    """Node temperatures and battery energy, plan against plant (thesis Figs. 7, 8)."""
    plt = pyplot_agg()
    p = lap.solution.profile
    s_km = p.s_m / 1e3
    fig, ax = plt.subplots(2, 1, figsize=(11, 7), sharex=True)
    for i, n in enumerate(NODES):
        ax[0].plot(s_km, lap.temperatures_degC[i, :-1], color=f"C{i}", lw=1.2, label=n)
        ax[0].plot(s_km, plant_t[i], color=f"C{i}", lw=0.9, ls="--")
        ax[0].axhline(limits_degC(cfg.thermal)[i], color=f"C{i}", lw=0.6, ls=":")
    ax[0].set_ylabel("temperature [degC]")
    ax[0].legend(fontsize=8, ncol=6)
    ax[0].set_title(title, fontsize=10)
    ax[1].plot(s_km, p.E_b_J / 1e6, lw=1.2, label="plan")
    ax[1].plot(run.s_m / 1e3, run.E_b_J / 1e6, lw=0.9, ls="--", label="plant")
    ax[1].set_ylabel("battery energy [MJ]")
    ax[1].set_xlabel("track position s [km]")
    ax[1].legend(fontsize=8)
    save_figure(fig, ax, path)
