"""Identification of the planner's convex model from the reference plant (thesis appendices
A-C), and validation of a plan on the plant (thesis Figs. 7, 8).

Duty cycle (appendix B): the motor operating points (speed, torque) of the thermally
unconstrained optimum over one lap in time, followed by a regenerating part: the same points
with the torque reversed for a fraction of the lap (default 0.5), so that the fits also cover
the regeneration half plane. The plant runs it from a cold start; the temperatures rise over
the cycle, which spreads the temperature-dependent copper losses. To it we add the planner's
own thermally limited laps, driven on the plant (``identify``).

Fits:
- T_max, c_m1, c_m2 (12), (13): the plant's torque envelope; T_max its low-speed plateau,
  (c_m1, c_m2) a least-squares line of its power in the power-limited regime (speeds above
  1.4 times the end of the plateau; the rounded knee between is what (12)-(13) cannot follow);
- alpha_m (15): least squares of P_dc - P_m = alpha P_m^2 over the cycle (per motor);
- Q_i(omega) (16): a table over the motor speed (``speed_grid``: knots evenly over the
  speeds of the data), one convex least-squares problem per node with every matrix positive
  semidefinite (CVXPY, Clarabel's PSD cone), over the normalised features of
  ``models.motor``; one knot is the thesis' single Q_i;
- c_i, k_ij: the network simulated with the *fitted* losses (as the thesis does, so that the
  loss-model error is not fitted away) against the plant's temperatures, by
  scipy.optimize.least_squares on the logarithms of the twelve coefficients;
- alpha_b (21) and the piecewise-affine P_oc (23): least squares on the plant battery.

RMSE of the losses is reported relative to the node's mean loss over the cycle (the thesis'
percentages), of temperatures in degC.
"""

from __future__ import annotations

import dataclasses
import warnings
from dataclasses import dataclass

import cvxpy as cp
import numpy as np
from scipy.linalg import expm
from scipy.optimize import least_squares

from lap_planner.core.errors import ConfigError, SolveError
from lap_planner.core.models import motor
from lap_planner.core.models import thermal as tn
from lap_planner.core.params import (COPPER_COEFF_PERK, COPPER_NODES, LOSS_FEATURES,
                                     NODE_NAMES, POWER_PIECES, POWER_TERMS, SPEED_KNOTS, Config,
                                     NodeLosses, NodePowerTerms, NodeTemperatureCoefficients,
                                     ThermalParams, config_yaml, with_overrides)
from lap_planner.core.plant import Battery, Motor, PlantRun, ThermalPlant, terminal_power_W

EDGE_NAMES = ("sf_rt", "rt_pm", "rt_st", "st_wd", "wd_ew", "st_inf")


@dataclass(frozen=True)
class DutyCycle:
    """Motor operating points over time, per motor: (K,) arrays."""

    t_s: np.ndarray
    omega_radps: np.ndarray
    torque_Nm: np.ndarray

    @property
    def steps_s(self) -> np.ndarray:
        """How long each point is held [s], (K,): to the next point, the last as the one
        before it."""
        t = self.t_s
        return np.diff(t, append=t[-1] + (t[-1] - t[-2]))

    def check(self, source: str = "duty cycle") -> None:
        for name in ("t_s", "omega_radps", "torque_Nm"):
            arr = getattr(self, name)
            bad = ~np.isfinite(arr)
            if bad.any():
                raise ConfigError(f"{source}: {name}[{int(np.argmax(bad))}] = "
                                  f"{arr[np.argmax(bad)]}; allowed: finite numbers")
        if np.any(np.diff(self.t_s) <= 0):
            raise ConfigError(f"{source}: t_s must increase strictly")
        if np.any(self.omega_radps < 0):
            raise ConfigError(f"{source}: omega_radps must be >= 0")


def lap_cycle(sol, cfg: Config, dt_s: float = 0.25) -> DutyCycle:
    """A solution's lap in time: its motor speed and torque per motor every ``dt_s``."""
    p = sol.profile
    t_nodes = np.concatenate([[0.0], np.cumsum(p.dt_s)])
    torque = p.F_m_N / (cfg.motor.count * motor.wheel_ratio(cfg, p.gamma))
    t = np.arange(0.0, t_nodes[-1], dt_s)
    return DutyCycle(t_s=t, omega_radps=np.interp(t, t_nodes[:-1], p.omega_m_radps),
                     torque_Nm=np.interp(t, t_nodes[:-1], torque))


def duty_cycle(sol, cfg: Config, dt_s: float = 0.25, regeneration_fraction: float = 0.5
               ) -> DutyCycle:
    """Appendix B from a (thermally unconstrained) solution: its lap in time, then a
    regenerating part with the torque reversed for ``regeneration_fraction`` of the lap."""
    lap = lap_cycle(sol, cfg, dt_s)
    t, w, tq = lap.t_s, lap.omega_radps, lap.torque_Nm
    k = int(regeneration_fraction * t.size)
    t_all = np.concatenate([t, t[-1] + dt_s + t[:k]])
    return DutyCycle(t_s=t_all, omega_radps=np.concatenate([w, w[:k]]),
                     torque_Nm=np.concatenate([tq, -np.abs(tq[:k])]))


@dataclass(frozen=True)
class PlantTrace:
    """The plant along a duty cycle: node losses (6, K) [W], temperatures (6, K) [degC],
    mechanical power P_m (K,) [W], per motor."""

    cycle: DutyCycle
    p_m_W: np.ndarray
    losses_W: np.ndarray
    theta_degC: np.ndarray


def run_plant(cfg: Config, cycle: DutyCycle, theta0_degC=None) -> PlantTrace:
    """Drive the plant's motor and network along the cycle (explicit steps) from
    ``theta0_degC`` (6,) [degC], by default a cold start at the coolant temperature."""
    cycle.check()
    motor_ = Motor(cfg.plant.motor, cfg.motor.max_speed_radps)
    thermal = ThermalPlant(cfg)
    theta = (np.full(6, cfg.plant.thermal.coolant_temperature_degC) if theta0_degC is None
             else np.array(theta0_degC, dtype=float))
    dt = cycle.steps_s
    step_max = 0.5 * thermal.max_stable_step_s()
    losses, temps, power = [], [], []
    for k in range(cycle.t_s.size):
        pt = motor_.operate(cycle.torque_Nm[k], cycle.omega_radps[k], theta[4], theta[5])
        loss = pt.losses_W[:, 0]
        temps.append(theta.copy())
        losses.append(loss)
        power.append(float(pt.torque_Nm[0]) * cycle.omega_radps[k])
        sub = max(1, int(np.ceil(dt[k] / step_max)))
        for _ in range(sub):
            theta = theta + dt[k] / sub * thermal.derivative(theta, loss)
    return PlantTrace(cycle=cycle, p_m_W=np.array(power), losses_W=np.array(losses).T,
                      theta_degC=np.array(temps).T)


def speed_grid(traces, knots: int) -> tuple[float, ...]:
    """``knots`` motor speeds [rad/s] evenly over the range the traces run at (one knot: a
    single Q_i for all speeds, the thesis' form)."""
    w = np.concatenate([t.cycle.omega_radps for t in traces])
    if knots == 1:
        return (0.0,)
    return tuple(float(x) for x in np.linspace(w.min(), w.max(), knots))


def fitted_losses_W(th: ThermalParams, trace: PlantTrace) -> np.ndarray:
    """The losses (16) of ``th`` along a plant trace [W], (6, K)."""
    return motor.node_losses_W(th, trace.cycle.omega_radps, trace.p_m_W, trace.theta_degC)


def loss_rmse(th: ThermalParams, traces) -> dict[str, float]:
    """RMSE of the losses of ``th`` against the plant over the traces, relative to each
    node's mean loss (the thesis' percentages)."""
    fit = np.hstack([fitted_losses_W(th, t) for t in traces])
    plant = np.hstack([t.losses_W for t in traces])
    return {n: float(np.sqrt(np.mean((fit[i] - plant[i]) ** 2))
                     / max(float(np.mean(np.abs(plant[i]))), 1e-9))
            for i, n in enumerate(NODE_NAMES)}


def fit_losses(traces, grid: tuple[float, ...],
               temperature_coeff: NodeTemperatureCoefficients | None = None,
               power_terms: bool = True) -> NodeLosses:
    """Q_i(omega) at the knots ``grid`` [rad/s], each PSD, and with ``power_terms`` the
    coefficients of (16)'s power terms at each knot, each >= 0 (``models.motor.power_terms``),
    per node by one convex least-squares problem over all traces (CVXPY, Clarabel's PSD
    cone): the loss is linear in the matrices and coefficients of the knots, weighted by
    ``models.motor.speed_weights``; with ``temperature_coeff`` (beta_i, given) it is fitted
    to the plant's loss divided by the node's temperature factor 1 + beta_i (theta_i - 20
    degC)."""
    w = np.concatenate([t.cycle.omega_radps for t in traces])
    p = np.concatenate([t.p_m_W for t in traces])
    theta = np.hstack([t.theta_degC for t in traces])
    plant = np.hstack([t.losses_W for t in traces])
    weights = motor.speed_weight_matrix(grid, w)
    coeff = temperature_coeff or NodeTemperatureCoefficients()
    shell = ThermalParams(losses=NodeLosses(temperature_coeff_perK=coeff))
    tables, terms = {}, {}
    for i, node in enumerate(NODE_NAMES):
        x = motor.features(node, w, p, theta[i])
        y = plant[i] / motor.temperature_factor(shell, node, theta[i])
        k = LOSS_FEATURES[node]
        scale = max(float(np.mean(np.abs(y))), 1e-9)
        # x^T Q x = sum_ab Q_ab x_a x_b: linear in Q; one column per entry of Q
        design = np.einsum("an,bn->nab", x, x).reshape(x.shape[1], k * k)
        qs = [cp.Variable((k, k), symmetric=True) for _ in grid]
        fit = sum(cp.multiply(weights[j], design @ cp.vec(q, order="C"))
                  for j, q in enumerate(qs))
        cs = [cp.Variable(POWER_TERMS, nonneg=True) for _ in grid] if power_terms else []
        if cs:
            shape = np.array(motor.power_terms(p)).T                       # (samples, terms)
            fit = fit + sum(cp.multiply(weights[j], shape @ c) for j, c in enumerate(cs))
        problem = cp.Problem(cp.Minimize(cp.sum_squares(fit - y / scale)), [q >> 0 for q in qs])
        with warnings.catch_warnings():      # "optimal_inaccurate" is accurate enough here
            warnings.simplefilter("ignore", UserWarning)
            try:
                problem.solve(solver=cp.CLARABEL)
            except cp.error.SolverError:
                problem.solve(solver=cp.SCS, eps=1e-9, max_iters=200000)
        if any(q.value is None for q in qs):
            raise SolveError(f"the loss fit of node {node} failed ({problem.status})")
        mats = []
        for q in qs:
            qv = 0.5 * (q.value + q.value.T) * scale
            lam, vec = np.linalg.eigh(qv)
            # PSD with a margin, so that the matrix stays PSD when written with 6 digits
            # (an error of 5e-6 of the largest entry in each of up to 16 entries)
            mats.append((vec * np.maximum(lam, 1e-4 * max(lam.max(), 1e-9))) @ vec.T)
        tables[node] = NodeLosses.flat(mats)
        terms[node] = tuple(float(max(x, 0.0)) * scale for c in cs for x in c.value) \
            if cs else (0.0,) * (POWER_TERMS * len(grid))
    return NodeLosses(speed_grid_radps=tuple(grid), temperature_coeff_perK=coeff,
                      power_terms_W=NodePowerTerms(**terms), **tables)


NETWORK_DRIVES = ("plant", "model")     # the losses the network is fitted under


def fit_network(cfg: Config, traces, losses: NodeLosses, start: ThermalParams,
                drive: str = "model") -> tuple[ThermalParams, float]:
    """c_i, k_ij so that the network follows the plant's temperatures over the traces (each
    from its own start), driven by the plant's own losses (``drive="plant"``: the network's
    own error only, so that it is the plant's network) or by the *fitted* ones (``"model"``,
    the thesis' way: the network also absorbs the loss model's error on these traces, which
    does not carry over to other laps); returns the fitted network (with ``losses``) and the
    RMSE over all nodes [degC] of the drive it was fitted under."""
    if drive not in NETWORK_DRIVES:
        raise ValueError(f"drive {drive!r}; allowed: " + ", ".join(NETWORK_DRIVES))
    follow = plant_driven_temperatures_degC if drive == "plant" else cycle_temperatures_degC
    def params(z):
        vals = np.exp(z)
        return dataclasses.replace(
            start, losses=losses,
            capacity_JpK=dataclasses.replace(start.capacity_JpK,
                                             **dict(zip(NODE_NAMES, vals[:6]))),
            conductance_WpK=dataclasses.replace(start.conductance_WpK,
                                                **dict(zip(EDGE_NAMES, vals[6:]))))

    def residual(z):
        net = params(z)
        return np.concatenate([(follow(net, t) - t.theta_degC).ravel() for t in traces])

    z0 = np.log(np.concatenate([tn.capacities(start),
                                [getattr(start.conductance_WpK, e) for e in EDGE_NAMES]]))
    sol = least_squares(residual, z0, method="trf", x_scale=1.0, max_nfev=200)
    fitted = params(sol.x)
    return fitted, float(np.sqrt(np.mean(sol.fun ** 2)))


def cycle_temperatures_degC(network: ThermalParams, trace: PlantTrace) -> np.ndarray:
    """The network (with its own losses) along the duty cycle from the plant's start [degC],
    (6, K) (``models.thermal.simulate_in_time``)."""
    cycle = trace.cycle
    return tn.simulate_in_time(network, cycle.t_s, cycle.omega_radps, trace.p_m_W,
                               trace.theta_degC[:, 0])


def plant_driven_temperatures_degC(network: ThermalParams, trace: PlantTrace) -> np.ndarray:
    """The network driven by the plant's own losses along the duty cycle from the plant's
    start [degC], (6, K): each step's losses held over it, as the plant holds them
    (``run_plant``), and the network's exact solution for a held input (zero-order hold:
    theta+ = E theta + (I - E) K^-1 (P + b), E = exp(-C^-1 K h))."""
    cycle = trace.cycle
    k_mat = tn.conductance_matrix(network)
    rate = -k_mat / tn.capacities(network)[:, None]
    b = tn.coolant_vector(network)
    out = np.empty_like(trace.theta_degC)
    out[:, 0] = theta = trace.theta_degC[:, 0]
    steps: dict[float, tuple] = {}
    for k, h in enumerate(np.diff(cycle.t_s)):
        key = round(float(h), 9)
        if key not in steps:
            e = expm(rate * key)
            steps[key] = (e, np.linalg.solve(k_mat.T, (np.eye(6) - e).T).T)
        e, gain = steps[key]
        theta = e @ theta + gain @ (trace.losses_W[:, k] + b)
        out[:, k + 1] = theta
    return out


def network_rmse_per_node(network: ThermalParams, traces) -> dict[str, float]:
    """RMSE [degC] of each node of ``network`` against the plant over the traces."""
    err = np.hstack([cycle_temperatures_degC(network, t) - t.theta_degC for t in traces])
    return dict(zip(NODE_NAMES, map(float, np.sqrt(np.mean(err ** 2, axis=1)))))


def suggested_margins_degC(rmse_degC: dict[str, float], floor_degC: float) -> dict[str, float]:
    """The thermal margins the identification suggests: twice each node's temperature RMSE
    (the fitted network against the plant), rounded up to 0.1 degC, at least ``floor_degC``."""
    return {n: max(floor_degC, float(np.ceil(20.0 * r) / 10.0)) for n, r in rmse_degC.items()}


def fit_motor_limits(cfg: Config, pieces: int = POWER_PIECES) -> dict:
    """T_max, c_m1, c_m2 (per motor) from the plant's envelope (appendix A, Fig. 17), and
    ``pieces`` further pieces of (13): chords of the plant's power envelope at equal speed
    steps from the end of the torque plateau to the top speed, each lowered to lie under the
    envelope over its own interval (the one line of the thesis lies above the envelope at the
    knee by tens of N*m)."""
    motor = Motor(cfg.plant.motor, cfg.motor.max_speed_radps)
    w = np.linspace(10.0, cfg.motor.max_speed_radps, 200)
    env = motor.max_torque_Nm(w)
    t_max = float(env[0])
    # the power-limited regime: well past the knee where the torque plateau ends
    knee = w[np.argmax(env < 0.98 * t_max)]
    above = w >= 1.4 * knee
    power = env[above] * w[above]
    c1, c2 = np.polyfit(w[above], power, 1)
    chord_c1, chord_c2 = [], []
    if pieces:
        w = np.linspace(10.0, cfg.motor.max_speed_radps, 800)
        env = motor.max_torque_Nm(w)
        start = w[np.argmax(env < t_max * (1 - 1e-6))]
        at = np.linspace(start, cfg.motor.max_speed_radps, pieces + 1)
        p_at = np.interp(at, w, env * w)
        for a, b, pa, pb in zip(at, at[1:], p_at, p_at[1:]):
            slope = (pb - pa) / (b - a)
            inside = (w >= a) & (w <= b)
            over = max(0.0, float(np.max(slope * (w[inside] - a) + pa - env[inside] * w[inside],
                                         initial=0.0)))
            chord_c1.append(float(slope))
            chord_c2.append(float(pa - slope * a - over))
    return {"max_torque_Nm": t_max, "power_limit_c1_Nm": float(max(c1, 0.0)),
            "power_limit_c2_W": float(c2), "power_pieces_c1_Nm": chord_c1,
            "power_pieces_c2_W": chord_c2}


def fit_alpha_m(trace: PlantTrace) -> tuple[float, float]:
    """alpha_m of (15) per motor and its RMSE relative to the mean loss."""
    p = trace.p_m_W
    loss = trace.losses_W.sum(axis=0)
    alpha = float(np.sum(loss * p ** 2) / np.sum(p ** 4))
    return alpha, float(np.sqrt(np.mean((alpha * p ** 2 - loss) ** 2)) / np.mean(loss))


def fit_battery(cfg: Config, pieces: int = 3) -> dict:
    """alpha_b of (21) and the concave piecewise-affine P_oc of (23) from the plant battery."""
    bat = Battery(cfg)
    cap = cfg.plant.battery.capacity_J
    e = np.linspace(0.0, cap, 400)
    poc = bat.open_circuit_power_W(e)
    # alpha_b at a mid state of energy over +-300 kW
    p_b = np.linspace(-300e3, 300e3, 121)
    p_i = bat.internal_power_W(p_b, 0.5 * cap)
    alpha_b = float(np.sum((p_i - p_b) * p_b ** 2) / np.sum(p_b ** 4))
    rmse_b = float(np.sqrt(np.mean((alpha_b * p_b ** 2 - (p_i - p_b)) ** 2))
                   / np.mean(np.abs(p_i)))
    # pieces on equal shares of the P_oc rise, least squares each, then take their minimum
    edges = np.interp(np.linspace(poc[0], poc[-1], pieces + 1), poc, e)
    slopes, intercepts = [], []
    for a, b in zip(edges[:-1], edges[1:]):
        sel = (e >= a) & (e <= b)
        s_k, c_k = np.polyfit(e[sel], poc[sel], 1)
        slopes.append(float(s_k))
        intercepts.append(float(c_k))
    order = np.argsort(slopes)[::-1]
    slopes = [slopes[i] for i in order]
    intercepts = [intercepts[i] for i in order]
    approx = np.min([s * e + c for s, c in zip(slopes, intercepts)], axis=0)
    rmse_poc = float(np.sqrt(np.mean((approx - poc) ** 2)) / np.mean(poc))
    return {"loss_alpha_perW": alpha_b, "rmse_alpha_b": rmse_b, "poc_slope_WpJ": slopes,
            "poc_intercept_W": intercepts, "rmse_poc": rmse_poc}


# --------------------------------------------------------------------------------------------
# The whole identification, and validation of a plan on the plant
# --------------------------------------------------------------------------------------------

THESIS_RMSE_PCT = {"sf": 1.3, "rt": 4.8, "pm": 5.9, "st": 3.7, "wd": 5.9, "ew": 7.6}


PLANNED_LAPS = ("cold-start", "long-run")     # the planner's laps added to the duty cycle


def identify(track, cfg: Config, regeneration_fraction: float = 0.5, dt_s: float = 0.25,
             speed_knots: int = SPEED_KNOTS, planned_laps: bool = True,
             power_pieces: int = POWER_PIECES, copper_coeff_perK: float = COPPER_COEFF_PERK,
             network_drive: str = "plant", power_terms: bool = True, progress=None):
    """Everything of appendices A-C; returns (report dict, traces, fitted network with the
    fitted loss table as its losses).

    The data: appendix B's duty cycle from a cold start and, with ``planned_laps``, the
    planner's own thermally limited laps (``PLANNED_LAPS``, Algorithm 1 with ``cfg``) driven
    on the plant from their start temperatures: where the planner runs the motor, at its
    limits, which the unconstrained cycle (end-windings up to 360 degC) does not visit. The
    losses (a table at ``speed_knots`` speeds, the windings' with copper's temperature
    factor ``copper_coeff_perK``) and the network (under the plant's own losses or the
    fitted ones: ``network_drive``, see ``fit_network``) are fitted to all of it, and
    ``power_pieces`` chords added to (13), each node's loss with the power terms of (16)
    unless not ``power_terms``; the loss RMSE is reported on appendix B's cycle
    (the thesis' figure) and on all the data, the temperature RMSE of the planner's model
    (network and fitted losses) on all the data."""
    from lap_planner.core.scp import solve_lap
    say = progress or (lambda msg: None)
    lap = solve_lap(track, cfg, "off")
    traces = [run_plant(cfg, duty_cycle(lap.solution, cfg, dt_s, regeneration_fraction))]
    for name in PLANNED_LAPS if planned_laps else ():
        say(f"driving the planner's {name} lap on the plant")
        plan = solve_lap(track, cfg, name)
        traces.append(run_plant(cfg, lap_cycle(plan.solution, cfg, dt_s),
                                plan.temperatures_degC[:, 0]))
    grid = speed_grid(traces, speed_knots)
    say(f"fitting the losses at {len(grid)} motor speeds and the network")
    copper = NodeTemperatureCoefficients(**{n: copper_coeff_perK for n in COPPER_NODES})
    network, _ = fit_network(cfg, traces, fit_losses(traces, grid, copper, power_terms),
                             cfg.thermal, network_drive)
    losses = network.losses
    node_rmse = network_rmse_per_node(network, traces)     # the planner's model's
    temp_rmse = float(np.sqrt(np.mean(np.square(list(node_rmse.values())))))
    alpha_m, alpha_rmse = fit_alpha_m(traces[0])
    cycle = traces[0].cycle
    report = {
        "duty_cycle": {"points": int(cycle.t_s.size), "duration_s": float(cycle.t_s[-1]),
                       "regeneration_fraction": regeneration_fraction,
                       "planned_laps": list(PLANNED_LAPS if planned_laps else ()),
                       "points_all": int(sum(t.cycle.t_s.size for t in traces))},
        "motor": {**fit_motor_limits(cfg, power_pieces), "loss_alpha_perW": alpha_m,
                  "rmse_alpha_m": alpha_rmse},
        "losses": {"speed_grid_radps": list(grid),
                   "temperature_coeff_perK": dict(zip(NODE_NAMES, copper.as_tuple())),
                   "power_terms_W": {n: list(getattr(losses.power_terms_W, n))
                                     for n in NODE_NAMES},
                   **{n: list(getattr(losses, n)) for n in NODE_NAMES}},
        "loss_rmse": loss_rmse(network, traces[:1]),
        "loss_rmse_all": loss_rmse(network, traces),
        "min_eigenvalue": {n: float(np.linalg.eigvalsh(losses.matrices(n)).min())
                           for n in NODE_NAMES},
        "capacity_JpK": dict(zip(NODE_NAMES, map(float, tn.capacities(network)))),
        "conductance_WpK": {e: float(getattr(network.conductance_WpK, e)) for e in EDGE_NAMES},
        "temperature_rmse_degC": temp_rmse,
        "network_drive": network_drive,
        "temperature_rmse_plant_driven_degC": float(np.sqrt(np.mean(np.hstack(
            [plant_driven_temperatures_degC(network, t) - t.theta_degC for t in traces]) ** 2))),
        "temperature_rmse_per_node_degC": node_rmse,
        "margin_degC": suggested_margins_degC(node_rmse, cfg.thermal.margin_floor_degC),
        "battery": fit_battery(cfg),
    }
    return report, traces, network


MOTOR_KEYS = ("max_torque_Nm", "power_limit_c1_Nm", "power_limit_c2_W", "power_pieces_c1_Nm",
              "power_pieces_c2_W", "loss_alpha_perW")


def model_overrides(report: dict) -> dict:
    """The planner's model an identification report holds, as dotted config keys (for
    ``params.with_overrides``): the motor's limits and losses, the loss table with its
    temperature factors, and the network's capacities and conductances."""
    losses = report["losses"]
    return {
        **{f"motor.{k}": report["motor"][k] for k in MOTOR_KEYS if k in report["motor"]},
        "thermal.losses.speed_grid_radps": losses["speed_grid_radps"],
        **{f"thermal.losses.temperature_coeff_perK.{n}": v
           for n, v in losses.get("temperature_coeff_perK", {}).items()},
        **{f"thermal.losses.power_terms_W.{n}": v
           for n, v in losses.get("power_terms_W", {}).items()},
        **{f"thermal.losses.{n}": losses[n] for n in NODE_NAMES},
        **{f"thermal.capacity_JpK.{n}": v for n, v in report["capacity_JpK"].items()},
        **{f"thermal.conductance_WpK.{e}": v for e, v in report["conductance_WpK"].items()}}


def battery_energy_J(cfg: Config, trace: PlantTrace, energy0_J: float, end_s: float
                     ) -> np.ndarray:
    """The plant battery's energy [J] along a trace from ``energy0_J`` to ``end_s`` [s],
    each step's terminal power (``plant.terminal_power_W``) held over it: (K + 1,)."""
    battery = Battery(cfg)
    p_b = terminal_power_W(cfg, cfg.motor.count * trace.p_m_W, trace.losses_W)
    steps = np.diff(trace.cycle.t_s, append=end_s)
    out = [energy0_J]
    for p, h in zip(p_b, steps):
        out.append(battery.after_J(out[-1], float(p), float(h)))
    return np.array(out)


@dataclass(frozen=True)
class Validation:
    """The plant along a plan, at the plan's N nodes: temperatures (6, N) [degC] and battery
    energy (N,) [J] under the plan's duty cycle; and the car driving the plan (a PlantRun)."""

    theta_degC: np.ndarray
    energy_J: np.ndarray
    driven: PlantRun


TABLE_ITERATIONS = 30     # Problem 3 solves a CVT with a loss table needs (19-24 on Le Mans)


def identified_config(cfg: Config, report: dict) -> Config:
    """``cfg`` with the model of an identification ``report`` (``model_overrides``); with a
    loss table, Algorithm 1 allowed ``TABLE_ITERATIONS`` solves (a CVT's ratio and the
    table's reading settle together, slowly: 12 were too few)."""
    out = with_overrides(cfg, model_overrides(report), "identification report")
    if out.thermal.losses.speed_dependent:
        out = with_overrides(out, {"algorithm.max_iterations": max(
            out.algorithm.max_iterations, TABLE_ITERATIONS)})
    return out


def identified_config_yaml(cfg: Config, report: dict) -> str:
    """``identified_config`` as a YAML config file (``params.config_yaml``)."""
    losses = report["losses"]
    return config_yaml(identified_config(cfg, report), (
        "Written by `lap-planner identify`: the configuration it ran with, and the planner's\n"
        f"model identified from the plant (a loss table of {len(losses['speed_grid_radps'])} "
        "knot(s), the power terms and temperature\nfactors of (16), the pieces of (13), the "
        "network). Use it with --config (solve, validate,\nrace, ...) or as a ROS 2 "
        "--params-file."))


def validate(track, cfg: Config, lap, dt_s: float = 0.01) -> tuple[dict, Validation]:
    """A plan against the plant, two ways; returns (data, ``Validation``).

    - The thesis' (Figs. 7, 8): the plant's motor, network and battery subjected to the
      plan's EM duty cycle (``lap_cycle``: its motor speed and torque in time, linear between
      nodes, every ``dt_s``) from the plan's start temperatures: per-node temperature drift
      (largest |plan - plant| at the plan's nodes) and battery drift at the lap's end. This
      is the model's error.
    - ``driven``: the car on the plant driving the plan (its force and ratio over s fed
      forward, its speed the driver's braking reference, ``Plant.drive``): the same drifts
      and the plant's lap time. It adds the vehicle's discretisation to the model's error:
      (4)'s forward Euler gives each cell its first node's force, the driver reads the force
      linear between nodes, so where the force falls along a cell (at the power limit) the
      plant gains less speed, runs a little slower and cooler than the plan."""
    from lap_planner.core.plant import Plant
    p = lap.solution.profile
    theta0 = lap.temperatures_degC[:, 0]
    plan_t = lap.temperatures_degC[:, :-1]
    used_plan = lap.solution.energy_used_J
    budget = cfg.battery.energy_budget_J
    trace = run_plant(cfg, lap_cycle(lap.solution, cfg, dt_s), theta0)
    cycle_t = np.array([np.interp(p.t_s, trace.cycle.t_s, row) for row in trace.theta_degC])
    energy = battery_energy_J(cfg, trace, budget, p.dt_s.sum())
    used_cycle = budget - float(energy[-1])
    run = Plant(cfg).drive(track, p.v_max_mps, p.s_m, p.F_m_N, p.gamma, p.v_mps, dt_s,
                           theta0, budget)
    driven_t = np.array([np.interp(p.s_m, run.s_m, run.theta_degC[i]) for i in range(6)])
    used_driven = float(run.E_b_J[0] - run.E_b_J[-1])

    def drift(plant):
        return {n: float(np.max(np.abs(plan_t[i] - plant[i]))) for i, n in enumerate(NODE_NAMES)}

    def hottest(theta):
        return {n: float(np.max(theta[i])) for i, n in enumerate(NODE_NAMES)}

    data = {"temperature_drift_degC": drift(cycle_t),
            "max_plant_temperature_degC": hottest(trace.theta_degC),
            "max_plan_temperature_degC": hottest(plan_t),
            "battery_drift_pct": abs(used_cycle - used_plan) / used_plan * 100.0,
            "energy_used_plan_J": used_plan, "energy_used_plant_J": used_cycle,
            "lap_time_plan_s": lap.solution.lap_time_s, "dt_s": dt_s,
            "driven": {"temperature_drift_degC": drift(driven_t),
                       "max_plant_temperature_degC": hottest(run.theta_degC),
                       "battery_drift_pct": abs(used_driven - used_plan) / used_plan * 100.0,
                       "energy_used_plant_J": used_driven, "lap_time_plant_s": run.lap_time_s,
                       "envelope_clipped_steps": run.envelope_clipped}}
    return data, Validation(theta_degC=cycle_t, energy_J=np.interp(
        p.t_s, trace.cycle.t_s, energy[:-1]), driven=run)
