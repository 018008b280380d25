"""Receding-horizon Algorithm 1: what the planner node computes (pure core, no ROS).

The online planner keeps a *reference plan*, the offline long-run optimum (Algorithm 1 with
theta(0) = theta(S), thesis II-F) on the planner's grid, and re-plans from the measured state:

- the horizon starts at the first grid node ahead of the car and covers one lap (default:
  the rest of this lap and over the line into the next one up to the car's position) or
  ``planner.horizon_m``;
- the network starts at the measured node temperatures and must end no hotter than the
  reference lap's periodic temperatures there (or than now, if hotter): the long-run
  condition at the end of the horizon, so every plan leaves a sustainable state;
- the battery starts with what is left of this lap's allocation, the next lap's allocation
  (``battery.energy_budget_J``, as in the thesis' energy per lap) begins at the line, and the
  horizon ends with at least the reference's energy there;
- Problem 3 is solved at the previous plan's speed (warm start) ``planner.replan_iterations``
  times (one by default: a real-time iteration of Algorithm 1, which converges over
  successive replans since the horizon moves little between them).

A ``Plan`` is indexed by the position along the lap, so setpoints are taken at the measured
position whatever the plan's age.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from lap_planner.core.errors import SolveError
from lap_planner.core.models import thermal as tn
from lap_planner.core.models.powertrain import battery_discharge, wheel_ratio
from lap_planner.core.ocp import Horizon, OCPSolution, horizon_blocks, solve_blocks
from lap_planner.core.params import NODE_NAMES, Config, with_overrides
from lap_planner.core.scp import solve_lap
from lap_planner.core.track import Track, load_track, max_speed_profile, periodic_interp


@dataclass(frozen=True)
class VehicleState:
    """What the planner measured: lap position [m] in [0, L), speed [m/s], node temperatures
    [degC] (6,) in NODE_NAMES order, battery energy left of this lap's allocation [J]."""

    s_m: float
    v_mps: float
    theta_degC: np.ndarray
    energy_J: float


@dataclass(frozen=True)
class Plan:
    """A plan over a stretch of the lap starting at ``start_m``; arrays over its M nodes:
    distance from the start ``d_m`` (M,), predicted time ``t_s``, speed, motor force at the
    wheels (all motors) ``F_m_N``, ratio ``gamma``, battery energy ``E_b_J`` (M,) and node
    temperatures ``theta_degC`` (6, M). ``closed``: a one-lap plan, periodic in s."""

    start_m: float
    lap_length_m: float
    d_m: np.ndarray
    t_s: np.ndarray
    v_mps: np.ndarray
    F_m_N: np.ndarray
    gamma: np.ndarray
    E_b_J: np.ndarray
    theta_degC: np.ndarray
    closed: bool
    source: str                     # "reference" or "replan"
    solve_time_s: float = 0.0
    iterations: int = 0
    status: str = "optimal"
    dv_inf_mps: float | None = None
    lap_time_s: float = 0.0         # predicted time over the whole horizon
    E_end_J: float = 0.0            # battery energy after the last node
    design_ratio: float = 0.0       # gamma_1 (FGT) or gamma_max (CVT) of the plan

    @property
    def s_m(self) -> np.ndarray:
        """Lap position of each node [m], in [0, L)."""
        return (self.start_m + self.d_m) % self.lap_length_m

    def _distance(self, s_m) -> np.ndarray:
        d = np.mod(np.asarray(s_m, dtype=float) - self.start_m, self.lap_length_m)
        if not self.closed:             # a position behind an open plan's start: its start
            d = np.where(d > 0.5 * (self.lap_length_m + self.d_m[-1]), 0.0, d)
        return d

    def _interp(self, values: np.ndarray, d: np.ndarray) -> np.ndarray:
        if self.closed:                 # node M is node 0 again, one lap on
            return periodic_interp(self.d_m, self.lap_length_m, values, d)
        return np.interp(d, self.d_m, values)

    def sample(self, s_m) -> dict[str, np.ndarray]:
        """The plan at lap position(s) ``s_m`` [m]: v_mps, F_m_N, gamma, E_b_J, theta_degC
        ((6,) + shape of s)."""
        d = self._distance(s_m)
        out = {k: self._interp(getattr(self, k), d) for k in ("v_mps", "F_m_N", "gamma",
                                                             "E_b_J")}
        out["theta_degC"] = np.array([self._interp(row, d) for row in self.theta_degC])
        return out


@dataclass(frozen=True)
class Command:
    """One setpoint: motor force at the wheels of all motors [N], torque per motor [N*m],
    transmission ratio, target speed [m/s], target motor speed [rad/s], at lap position s."""

    s_m: float
    F_m_N: float
    torque_Nm: float
    gamma: float
    v_mps: float
    omega_m_radps: float


def command_at(cfg: Config, plan: Plan, s_m: float) -> Command:
    """The setpoint of ``plan`` at lap position ``s_m``."""
    p = plan.sample(s_m)
    gamma = float(p["gamma"])
    ratio = float(wheel_ratio(cfg, gamma))              # omega_m / v [rad/m]
    force = float(p["F_m_N"])
    return Command(s_m=float(s_m), F_m_N=force, torque_Nm=force / (cfg.motor.count * ratio),
                   gamma=gamma, v_mps=float(p["v_mps"]), omega_m_radps=ratio * float(p["v_mps"]))


def safe_command(cfg: Config, v_max_mps: float, s_m: float, gamma: float) -> Command:
    """Before any plan exists: no motor force, a target speed of ``safe_speed_fraction`` of
    v_max (the vehicle's speed loop brakes to it), the given ratio."""
    v = cfg.planner.safe_speed_fraction * v_max_mps
    ratio = float(wheel_ratio(cfg, gamma))
    return Command(s_m=float(s_m), F_m_N=0.0, torque_Nm=0.0, gamma=gamma, v_mps=v,
                   omega_m_radps=ratio * v)


def default_ratio(cfg: Config) -> float:
    """The ratio to hold before a plan exists: the fixed one if configured, else the one that
    reaches the top speed at the motor's speed limit (within the allowed range)."""
    t, veh = cfg.transmission, cfg.vehicle
    fixed = t.cvt.gear_ratio_max if cfg.is_cvt else t.fgt.gear_ratio
    if fixed is not None:
        return fixed
    lo, hi = ((t.cvt.gear_ratio_max_min, t.cvt.gear_ratio_max_max) if cfg.is_cvt
              else (t.fgt.gear_ratio_min, t.fgt.gear_ratio_max))
    top = cfg.motor.max_speed_radps * veh.wheel_radius_m / (veh.final_drive_ratio
                                                            * veh.top_speed_mps)
    return float(min(max(top, lo), hi))


@dataclass
class Replanner:
    """Builds and solves the horizon problems on the planner's own grid (``planner.ds_m``)."""

    cfg: Config
    track: Track = field(init=False)
    v_max_mps: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        c = self.cfg
        self.track = load_track(c.track.name, c.planner.ds_m, c.track.curvature_smoothing_m)
        self.v_max_mps = max_speed_profile(self.track, c.vehicle, c.mass_kg)

    @property
    def lap_length_m(self) -> float:
        return self.track.length_m

    def v_max_at(self, s_m: float) -> float:
        return float(self.track.at(self.v_max_mps, s_m))

    def reference(self) -> Plan:
        """The offline long-run optimum (Algorithm 1) on the planner grid, as a closed plan."""
        t0 = time.perf_counter()
        lap = solve_lap(self.track, self.cfg, "long-run")
        p = lap.solution.profile
        self.fix_ratio(lap.solution.design_ratio)
        return Plan(start_m=0.0, lap_length_m=self.lap_length_m, d_m=p.s_m.copy(),
                    t_s=p.t_s, v_mps=p.v_mps, F_m_N=p.F_m_N, gamma=p.gamma, E_b_J=p.E_b_J,
                    theta_degC=lap.temperatures_degC[:, :-1], closed=True, source="reference",
                    solve_time_s=time.perf_counter() - t0, iterations=len(lap.history),
                    status="converged" if lap.converged else "not converged",
                    lap_time_s=lap.solution.lap_time_s,
                    E_end_J=self.cfg.battery.energy_budget_J - lap.solution.energy_used_J,
                    design_ratio=lap.solution.design_ratio)

    def fix_ratio(self, ratio: float) -> None:
        """The car's gear ratio (FGT gamma_1, CVT gamma_max) is a design choice made once, by
        the reference plan: replans keep it fixed."""
        t = self.cfg.transmission
        if self.cfg.is_cvt and t.cvt.gear_ratio_max != ratio:
            self.cfg = with_overrides(self.cfg, {"transmission.cvt.gear_ratio_max": ratio})
        elif not self.cfg.is_cvt and t.fgt.gear_ratio != ratio:
            self.cfg = with_overrides(self.cfg, {"transmission.fgt.gear_ratio": ratio})

    def horizon_nodes(self, s_m: float) -> tuple[np.ndarray, bool]:
        """Grid indices of the horizon starting at the first node ahead of ``s_m``, and
        whether it is one whole lap (closed)."""
        n_lap, ds = self.track.n_points, self.track.ds_m
        i0 = int(np.ceil((s_m % self.lap_length_m) / ds - 1e-9)) % n_lap
        h = self.cfg.planner.horizon_m
        n = n_lap if h <= 0 or h >= self.lap_length_m else max(4, int(np.ceil(h / ds)))
        return (i0 + np.arange(n)) % n_lap, n == n_lap

    def replan(self, state: VehicleState, previous: Plan, reference: Plan,
               fail: bool = False) -> Plan:
        """Problem 3 from ``state`` over the horizon, warm-started at ``previous``'s speed.
        Raises SolveError/InfeasibleError when it fails (``fail``: a test hook)."""
        t0 = time.perf_counter()
        if fail:
            raise SolveError("injected solver failure (planner.fault_solver_failure_at_s)")
        cfg, track = self.cfg, self.track
        idx, closed = self.horizon_nodes(state.s_m)
        n, ds = idx.size, track.ds_m
        s_nodes = idx * ds
        sub = Track(name=f"{track.name}@{s_nodes[0]:.0f}m", length_m=n * ds,
                    s_m=np.arange(n) * ds, curvature_1pm=track.curvature_1pm[idx],
                    grade_rad=track.grade_rad[idx], xy_m=track.xy_m)
        end_s = (s_nodes[-1] + ds) % self.lap_length_m
        line = int(np.flatnonzero(idx == 0)[0]) if 0 in idx[1:] else None
        ref_start, ref_end = reference.sample(s_nodes[0]), reference.sample(end_s)
        ends_at_line = (idx[-1] + 1) % track.n_points == 0
        at_end = reference.E_end_J if ends_at_line else float(ref_end["E_b_J"])
        if line is not None:
            e_end = float(ref_end["E_b_J"])
        else:                # no line: keep the surplus or deficit the car has against the ref
            e_end = float(state.energy_J - (ref_start["E_b_J"] - at_end))
            e_end = max(0.0, min(at_end, e_end))
        energy0 = float(state.energy_J)
        if idx[0] == 0 and state.s_m % self.lap_length_m > 0.5 * ds:
            energy0 = cfg.battery.energy_budget_J       # the first node is over the line
        horizon = Horizon(theta0_degC=np.asarray(state.theta_degC, dtype=float),
                          theta_end_max_degC=ref_end["theta_degC"],
                          energy0_J=energy0, energy_end_min_J=e_end,
                          line_node=line)
        blocks = horizon_blocks(cfg.transmission.type, horizon, closed,
                                float(ref_end["v_mps"]))
        v_max = self.v_max_mps[idx]
        vbar = np.clip(previous.sample(s_nodes)["v_mps"], 1.0, v_max)
        sol, dv, done = None, None, 0
        for k in range(1, cfg.planner.replan_iterations + 1):
            done = k
            sol = solve_blocks(sub, cfg, blocks, v_max_mps=v_max, vbar_mps=vbar)
            v = sol.profile.v_mps
            if not np.all(np.isfinite(v)):
                raise SolveError("the horizon problem returned a non-finite speed profile")
            dv = float(np.max(np.abs(v - vbar)))
            if dv < cfg.algorithm.tolerance_mps:
                break
            vbar = np.clip(v, 1.0, v_max)
        return self._plan(sol, s_nodes[0], closed, horizon, time.perf_counter() - t0, done,
                          dv)

    def _plan(self, sol: OCPSolution, start_m: float, closed: bool, horizon: Horizon,
              solve_time_s: float, iterations: int, dv: float | None) -> Plan:
        cfg, p = self.cfg, sol.profile
        ds = self.track.ds_m
        # temperatures and battery re-simulated with the exact models from the measured state
        v, w, pm = p.v_mps, p.omega_m_radps, p.P_m_W / cfg.motor.count
        theta = tn.simulate(cfg.thermal, ds, v, w, pm, horizon.theta0_degC)[:, :-1]
        p_i, _ = battery_discharge(cfg, p.F_b_N * v, p.dtds_spm * ds, soe_dependent=True)
        used = np.concatenate([[0.0], np.cumsum(p_i * p.dtds_spm * ds)[:-1]])
        energy = horizon.energy0_J - used
        if horizon.line_node is not None:
            j = horizon.line_node
            energy[j:] = cfg.battery.energy_budget_J - (used[j:] - used[j])
        last = float(p_i[-1] * p.dtds_spm[-1] * ds)
        return Plan(start_m=float(start_m), lap_length_m=self.lap_length_m,
                    d_m=p.s_m.copy(), t_s=p.t_s, v_mps=v, F_m_N=p.F_m_N, gamma=p.gamma,
                    E_b_J=energy, theta_degC=theta, closed=closed, source="replan",
                    solve_time_s=solve_time_s, iterations=iterations, status=sol.stats.status,
                    dv_inf_mps=dv, lap_time_s=sol.lap_time_s, E_end_J=float(energy[-1]) - last,
                    design_ratio=sol.design_ratio)


def validate_state(state: VehicleState) -> str | None:
    """Why a measured state cannot be planned from (None if it can)."""
    theta = np.asarray(state.theta_degC, dtype=float).ravel()
    if theta.size != len(NODE_NAMES):
        return f"needs {len(NODE_NAMES)} node temperatures, got {theta.size}"
    if not np.all(np.isfinite([state.s_m, state.v_mps, state.energy_J, *theta])):
        return "a measured value is not finite"
    return None


# -- a worker process holding one Replanner (the planner node solves off its own process, so
# -- CVXPY and Clarabel never hold the node's interpreter lock) ----------------------------------

_WORKER: Replanner | None = None


def worker_init(cfg: Config) -> None:
    """Runs in the worker: SIGINT is for the node (which shuts the worker down), not for it;
    the worker runs at a lower priority than the nodes (setpoints before solves)."""
    import os
    import signal
    global _WORKER
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    os.nice(10)
    _watch_parent(os.getppid())
    _WORKER = Replanner(cfg)


def _watch_parent(parent: int, period_s: float = 0.25) -> None:
    """End this worker within ``period_s`` of its node's death (even by SIGKILL, which gives
    the pool no chance to shut it down): a worker must never outlive its node."""
    import os
    import threading

    def watch():
        while os.getppid() == parent:
            time.sleep(period_s)
        os._exit(0)

    threading.Thread(target=watch, name="parent-watch", daemon=True).start()


def worker_reference() -> Plan:
    return _WORKER.reference()


def worker_replan(state: VehicleState, previous: Plan, reference: Plan, fail: bool) -> Plan:
    _WORKER.fix_ratio(float(reference.design_ratio))
    return _WORKER.replan(state, previous, reference, fail=fail)
