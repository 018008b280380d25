"""Every plot lap_planner draws (matplotlib, Agg), each written atomically."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from lap_planner.core.models.thermal import limits_degC
from lap_planner.core.params import NODE_NAMES, Config
from lap_planner.core.scp import LapResult

NODES = NODE_NAMES


def write_plot(path: Path, cols: dict[str, np.ndarray], title: str,
               limits_degC: dict[str, float] | None = None,
               extra_speed: tuple[str, np.ndarray] | None = None,
               boundaries_m=()) -> None:
    """Speed and v_max, motor and battery power, battery energy (and node temperatures when
    they are known) over the lap position (a stint's: the lines at ``boundaries_m``)."""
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
    for a in ax:
        for b in boundaries_m:
            a.axvline(b / 1e3, color="0.3", lw=0.6, ls=":")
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


def plot_identification(path: Path, trace, network) -> None:
    """Fitted against plant losses per node (thesis Fig. 20) and the network's temperatures
    against the plant's (Fig. 21), along appendix B's duty cycle ``trace``; ``network`` holds
    the fitted losses."""
    from lap_planner.core.identify import cycle_temperatures_degC, fitted_losses_W
    plt = pyplot_agg()
    fig, ax = plt.subplots(3, 3, figsize=(12, 10))
    cyc = trace.cycle
    fitted = fitted_losses_W(network, trace)
    for i, n in enumerate(NODES):
        fit = fitted[i]
        a = ax.flat[i]
        a.plot(trace.losses_W[i], fit, ".", ms=2)
        top = max(trace.losses_W[i].max(), fit.max(), 1.0)
        a.plot([0, top], [0, top], "k-", lw=0.6)
        a.set_title(f"{n}: fitted vs plant loss [W]", fontsize=9)
    sim = cycle_temperatures_degC(network, trace)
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


def plot_validation(path: Path, lap: LapResult, curves, cfg: Config, title: str) -> None:
    """Node temperatures and battery energy, plan against plant (thesis Figs. 7, 8): the
    plant under the plan's duty cycle and the car driving the plan (``identify.Validation``)."""
    plt = pyplot_agg()
    p = lap.solution.profile
    s_km = p.s_m / 1e3
    run = curves.driven
    fig, ax = plt.subplots(2, 1, figsize=(11, 7), sharex=True)
    for i, n in enumerate(NODES):
        ax[0].plot(s_km, lap.temperatures_degC[i, :-1], color=f"C{i}", lw=1.2, label=n)
        ax[0].plot(s_km, curves.theta_degC[i], color=f"C{i}", lw=0.9, ls="--")
        ax[0].plot(run.s_m / 1e3, run.theta_degC[i], color=f"C{i}", lw=0.7, ls=":")
        ax[0].axhline(limits_degC(cfg.thermal)[i], color=f"C{i}", lw=0.6, ls="-.")
    ax[0].set_ylabel("temperature [degC]")
    ax[0].legend(fontsize=8, ncol=6)
    ax[0].set_title(title, fontsize=10)
    ax[1].plot(s_km, p.E_b_J / 1e6, lw=1.2, label="plan")
    ax[1].plot(s_km, curves.energy_J / 1e6, lw=0.9, ls="--", label="plant, duty cycle")
    ax[1].plot(run.s_m / 1e3, run.E_b_J / 1e6, lw=0.7, ls=":", label="plant, driven")
    ax[1].set_ylabel("battery energy [MJ]")
    ax[1].set_xlabel("track position s [km]")
    ax[1].legend(fontsize=8)
    save_figure(fig, ax, path)


def plot_optimality(path: Path, track, alg: LapResult, v_nl) -> None:
    """Algorithm 1 against the NLP and the contraction of the iteration (thesis Figs. 13-15)."""
    plt = pyplot_agg()
    s_km = track.s_m / 1e3
    fig, ax = plt.subplots(3, 1, figsize=(11, 8.5))
    v_alg = alg.speeds_mps[-1]
    ax[0].plot(s_km, v_alg * 3.6, lw=1.3, label="Algorithm 1")
    if v_nl is not None:
        ax[0].plot(s_km, v_nl * 3.6, lw=0.9, ls="--", label="Problem 1 (NLP)")
        ax[1].plot(s_km, (v_nl - v_alg) * 3.6, lw=1.0, color="C3")
    ax[0].set_ylabel("speed [km/h]")
    ax[0].legend(fontsize=8)
    ax[1].set_ylabel("NLP - Algorithm 1 [km/h]")
    ax[1].set_xlabel("track position s [km]")
    k = np.arange(len(alg.speeds_mps))
    ax[2].semilogy(k[:-1], [np.max(np.abs(v - v_alg)) for v in alg.speeds_mps[:-1]], "o-",
                   label="to the final iterate")
    if v_nl is not None:
        ax[2].semilogy(k, [np.max(np.abs(v - v_nl)) for v in alg.speeds_mps], "s-",
                       label="to the NLP solution")
    ax[2].set_xlabel("solve (0 = Problem 2)")
    ax[2].set_ylabel("max abs speed difference [m/s]")
    ax[2].legend(fontsize=8)
    save_figure(fig, ax, path)


def plot_sweep(out: Path, keys: list[str], rows: list[dict], fronts: dict[str, np.ndarray]
               ) -> list[Path]:
    """``pareto.png``: lap time against energy used and against the hottest node, every point
    that solved, its front drawn; ``heatmap.png`` (two keys or more): lap time over the first
    two keys (the best over any others), failed points crossed. Returns the files written."""
    from lap_planner.core.sweep import column, hottest
    plt = pyplot_agg()
    lap = column(rows, "lap_time_s")
    energy = column(rows, "energy_used_J") / 1e6
    fig, ax = plt.subplots(1, 2, figsize=(11, 4.5))
    for a, x, name, label in ((ax[0], energy, "energy", "energy used [MJ]"),
                              (ax[1], hottest(rows), "temperature", "hottest node [degC]")):
        a.scatter(x, lap, s=14, color="0.6", label="points")
        front = fronts[name]
        order = np.argsort(x[front])
        a.plot(x[front][order], lap[front][order], "o-", color="C3", ms=4, label="Pareto front")
        a.set_xlabel(label)
        a.set_ylabel("lap time [s]")
        a.legend(fontsize=8)
    written = [out / "pareto.png"]
    save_figure(fig, ax, written[0])
    numeric = [k for k in keys if all(isinstance(r[k], (int, float)) for r in rows)]
    if len(numeric) >= 2 and rows:
        kx, ky = numeric[:2]
        xs = sorted({r[kx] for r in rows})
        ys = sorted({r[ky] for r in rows})
        if len(xs) * len(ys) <= 10_000:
            z = np.full((len(ys), len(xs)), np.nan)
            failed = np.zeros_like(z, dtype=bool)
            for r, t in zip(rows, lap):
                i, j = ys.index(r[ky]), xs.index(r[kx])
                if np.isfinite(t):
                    z[i, j] = t if np.isnan(z[i, j]) else min(z[i, j], t)
                else:
                    failed[i, j] = True
            fig, a = plt.subplots(figsize=(7, 5.5))
            mesh = a.imshow(z, origin="lower", aspect="auto", cmap="viridis_r",
                            extent=(-0.5, len(xs) - 0.5, -0.5, len(ys) - 0.5))
            fig.colorbar(mesh, ax=a, label="lap time [s]")
            fy, fx = np.nonzero(failed & np.isnan(z))
            a.plot(fx, fy, "x", color="C3", ms=8, label="failed")
            a.set_xticks(range(len(xs)), [f"{v:.4g}" for v in xs], rotation=45, fontsize=7)
            a.set_yticks(range(len(ys)), [f"{v:.4g}" for v in ys], fontsize=7)
            a.set_xlabel(kx)
            a.set_ylabel(ky)
            if len(fx):
                a.legend(fontsize=8)
            written.append(out / "heatmap.png")
            save_figure(fig, a, written[-1])
    return written


def plot_frontier(path: Path, points, axis, title: str) -> None:
    """``frontier.png``: the lap time against the axis' value (infeasible values marked), and
    its slope between neighbours against the points' prices."""
    from lap_planner.core.frontier import slopes
    plt = pyplot_agg()
    fig, ax = plt.subplots(1, 2, figsize=(11, 4.5))
    ok = sorted((p for p in points if p.status == "ok"), key=lambda p: p.value)
    x = np.array([p.value for p in ok]) / axis.scale
    label = f"{axis.name} [{axis.unit}]"
    per = axis.unit.replace("degC", "K")
    ax[0].plot(x, [p.lap_time_s for p in ok], "o-", color="C0", ms=4, label="best lap")
    bad = [p.value / axis.scale for p in points if p.status != "ok"]
    if ok and bad:
        ax[0].plot(bad, np.full(len(bad), max(p.lap_time_s for p in ok)), "x", color="C3",
                   label="infeasible or failed")
    ax[0].set_xlabel(label)
    ax[0].set_ylabel("lap time [s]")
    ax[0].legend(fontsize=8)
    ax[1].plot(x, [p.price for p in ok], "o", color="C0", ms=4,
               label="sensitivity (dual) at each point")
    mids = slopes(points, axis.scale)
    if mids:
        m = np.array(mids)
        ax[1].plot(m[:, 0] / axis.scale, m[:, 1], "s", mfc="none", color="C3", ms=6,
                   label="frontier's slope between neighbours")
    ax[1].set_xlabel(label)
    ax[1].set_ylabel(f"d lap time / d {axis.name} [s/{per}]")
    ax[1].legend(fontsize=8)
    fig.suptitle(title, fontsize=10)
    save_figure(fig, ax, path)
