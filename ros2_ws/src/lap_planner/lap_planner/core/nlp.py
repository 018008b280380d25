"""Problem 1 (thesis II-F): the full nonlinear problem in CasADi, solved with IPOPT (MUMPS).

The same grid, the same scaled variables (named as in ``ocp``: dtds, v, E_kin, F_m, gamma,
gamma_max, theta, P_loss, P_mid, F_i, E_b, P_oc) and the same equations (``core.models``, evaluated
in CasADi) as Problem 3, but with the speed free: the motor speed (9), the node losses (16),
the thermal network (17) and the battery (24) are evaluated at the solution's own speed
instead of a given vbar, which makes them nonlinear. The objective is Problem 3's (lap time
plus the same vanishing prices), so that the two are comparable. Exact first and second
derivatives come from CasADi (SX). The network averages the same cells as the SOCP it starts
from (``averaged``, see ``models.thermal``), with P_mid, the losses at those cells' midpoint
inputs (variables of the averaged cells only: elsewhere nothing would pin them).

IPOPT is started from Algorithm 1's solution (the thesis' recommendation); ``ones`` starts
every scaled variable at one instead, to show the fragility the thesis reports.
``residuals`` re-evaluates every constraint of Problem 1 in numpy (the same equations in
the numpy algebra), independently of CasADi.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from lap_planner.core.models import battery as bt
from lap_planner.core.models import motor as mt
from lap_planner.core.models import thermal as tn
from lap_planner.core.models import vehicle as vh
from lap_planner.core.models.algebra import CASADI, NUMPY
from lap_planner.core.models.scale import (BALANCE, ENERGY, FORCE, KINETIC_PRICE, LETHARGY,
                                           LOSS, POWER, SPEED, THETA)
from lap_planner.core.models.scenario import ThermalScenario, scenario
from lap_planner.core.models.transmission import transmission
from lap_planner.core.ocp import (OCPSolution, Profile, Sensitivities, SolveStats,
                                  sensitivities_of)
from lap_planner.core.params import NODE_NAMES, Config, iter_values
from lap_planner.core.track import Track

SUCCESS = {"Solve_Succeeded": 0, "Solved_To_Acceptable_Level": 0}
ITERATION_LIMIT = {"Maximum_Iterations_Exceeded": 1, "Maximum_CpuTime_Exceeded": 1}
FLOOR = 1e-3        # the least scaled dt/ds, v and P_oc (keeps IPOPT away from 1/0)

@dataclass
class _Layout:
    """Slices of the decision vector: name -> (start, shape)."""

    entries: dict = field(default_factory=dict)
    size: int = 0

    @classmethod
    def of(cls, n: int, averaged: int) -> _Layout:
        """The variables of Problem 1 in the names and scaled units of the SOCPs (``ocp``,
        ``models.scale``) for a grid of n nodes with ``averaged`` cells averaged."""
        lay = cls()
        for name, shape in (("dtds", (n,)), ("v", (n,)), ("E_kin", (n,)), ("F_m", (n,)),
                            ("gamma", (n,)), ("gamma_max", (1,)), ("theta", (6, n + 1)),
                            ("P_loss", (6, n)), ("P_mid", (6, averaged)), ("F_i", (n,)),
                            ("E_b", (n + 1,)), ("P_oc", (n,))):
            lay.add(name, shape)
        return lay

    def add(self, name: str, shape: tuple) -> None:
        self.entries[name] = (self.size, shape)
        self.size += int(np.prod(shape))

    def get(self, x, name):
        start, shape = self.entries[name]
        flat = x[start:start + int(np.prod(shape))]
        if isinstance(x, np.ndarray):
            return flat.reshape(shape, order="F") if len(shape) > 1 else flat
        return ca.reshape(flat, *shape) if len(shape) > 1 else flat

    def put(self, x: np.ndarray, name: str, value) -> None:
        start, shape = self.entries[name]
        x[start:start + int(np.prod(shape))] = np.broadcast_to(
            np.asarray(value, dtype=float), shape).ravel(order="F")


@dataclass(frozen=True)
class NLPResult:
    status: int                  # 0 converged, 1 iteration limit, 2 failure
    return_status: str           # IPOPT's own word
    iterations: int
    lap_time_s: float
    setup_time_s: float          # building the CasADi functions and derivatives
    solve_time_s: float          # IPOPT
    max_dv_mps: float            # largest speed difference to the start point
    max_violation: float         # of Problem 1's constraints, evaluated in numpy (scaled)
    x: np.ndarray
    solution: OCPSolution | None     # None when IPOPT did not converge
    lam_x: np.ndarray | None = None  # IPOPT's multipliers at x (bounds, rows): a warm start
    lam_g: np.ndarray | None = None


MAX_VIOLATION = 1e-6       # largest scaled violation of a row or bound a solution may have

# what Problem 1 holds as bounds only (``Problem1.set_bounds``), as dotted config prefixes
BOUND_KEYS = ("battery.energy_budget_J", "thermal.limit_degC.", "thermal.margin_degC.",
              "thermal.margin_floor_degC")


class Problem1:
    """Problem 1 for one track, configuration and thermal scenario."""

    def __init__(self, track: Track, cfg: Config, initial: ThermalScenario | str,
                 v_max_mps: np.ndarray, averaged: np.ndarray):
        initial = scenario(initial)
        if not initial.constrained:
            raise ValueError("Problem 1 includes the thermal network: needs cold-start or "
                             "long-run")
        t0 = time.perf_counter()
        self.track, self.cfg, self.initial, self.v_max = track, cfg, initial, v_max_mps
        self.averaged = np.asarray(averaged, dtype=float)    # (N,): the cells averaged
        self.cells = np.flatnonzero(self.averaged).tolist()
        self.after = [(c + 1) % track.n_points for c in self.cells]
        self.transmission = transmission(cfg)
        self.layout = _Layout.of(track.n_points, len(self.cells))
        x = ca.SX.sym("x", self.layout.size)
        g, lbg, ubg = self._constraints(x, CASADI)
        self.lbg, self.ubg = np.concatenate(lbg), np.concatenate(ubg)
        self.lbx, self.ubx = self._bounds()
        f = self._objective(x)
        self._g_fun = ca.Function("g", [x], [g])
        self._f_fun = ca.Function("f", [x], [f])
        s = cfg.solver
        opts = {"ipopt.print_level": 5 if s.verbose else 0, "print_time": False,
                "ipopt.sb": "yes", "ipopt.linear_solver": "mumps",
                "ipopt.max_iter": s.nlp_max_iterations, "ipopt.tol": 1e-8,
                "ipopt.constr_viol_tol": 1e-9, "ipopt.acceptable_tol": 1e-6}
        self._opts = opts
        self._x, self._f, self._g = x, f, g
        self._solvers = {}
        self.setup_time_s = time.perf_counter() - t0

    # ---- model ------------------------------------------------------------------------------
    def _constraints(self, x, ops):
        """Rows g(x) with bounds, from the equations of ``core.models``; ``ops`` is CASADI
        (symbolic) or NUMPY (checking)."""
        cfg, tr, lay = self.cfg, self.track, self.layout
        n, cell = tr.n_points, tr.cell_m
        mot, bat = cfg.motor, cfg.battery
        get = lambda name: lay.get(x, name)          # noqa: E731
        dtds, v, e_kin, f_m, gamma = (get(k) for k in ("dtds", "v", "E_kin", "F_m", "gamma"))
        theta, p_loss, p_mid, f_i, e_b, p_oc = (get(k) for k in ("theta", "P_loss", "P_mid",
                                                                 "F_i", "E_b", "P_oc"))
        rows, lo, hi = [], [], []

        def geq(expr, size):                          # expr >= 0
            rows.append(expr)
            lo.append(np.zeros(size))
            hi.append(np.full(size, np.inf))

        def eq(expr, size):                           # expr == 0
            rows.append(expr)
            lo.append(np.zeros(size))
            hi.append(np.zeros(size))

        dtds_si, v_si = dtds * LETHARGY, v * SPEED
        # (2), (3)
        geq(dtds * v - vh.lethargy_product(), n)
        geq(e_kin - vh.kinetic_coefficient(cfg.mass_kg) * v ** 2, n)
        # (4), (5), (6), (11)
        res = vh.resistance(cfg, cfg.mass_kg, tr.grade_rad)
        f_p = vh.propulsion_force(res, cell, e_kin, ops.shift(e_kin), ops)
        for row in vh.drivetrain_rows(cfg.drivetrain_efficiency, f_p, f_m):
            geq(row, n)
        # (10)
        self.transmission.nlp_rows(gamma, get("gamma_max"), n, geq, eq)
        # (12)-(14); where the rows of (13) are in g (their multipliers price the power)
        lim, start = mt.limits(cfg), sum(np.size(r) for r in lo)
        for row in mt.limit_rows(lim, f_m, gamma, dtds):
            geq(row, n)
        pieces = mt.power_rows(lim)
        self.power_g = slice(start + pieces.start * n, start + pieces.stop * n)
        # (9), (16): losses at the solution's own speed
        omega = ops.mul(gamma, float(mt.wheel_ratio(cfg)) * v_si)
        p_m = ops.mul(f_m, FORCE / mot.count * v_si)
        m, at, nxt = len(self.cells), self.cells, self.after
        if m:
            omega_mid = 0.5 * (omega[at] + omega[nxt])
        for i, node in enumerate(NODE_NAMES):
            t_i = THETA * ops.row(theta, i, n)
            x_i = mt.loss_features(node, ops.ones(n), omega, p_m, t_i)
            geq(ops.row(p_loss, i) - mt.node_loss(cfg.thermal, node, x_i, omega, p_m, ops,
                                                  t_i), n)
            if m:                    # ... and at the midpoint inputs of the averaged cells
                t_next = THETA * ops.row(theta[:, 1:], i)
                t_mid = 0.5 * (t_i[at] + t_next[at])
                p_mid_w = 0.5 * (p_m[at] + p_m[nxt])
                x_mid = mt.loss_features(node, ops.ones(m), omega_mid, p_mid_w, t_mid)
                geq(ops.row(p_mid, i) - mt.node_loss(cfg.thermal, node, x_mid, omega_mid,
                                                     p_mid_w, ops, t_mid), m)
        # (17) with 1/v -> dt/ds, the cell heat of models.thermal; (19)
        h, h_next, heat = self._heat(dtds_si, theta, p_loss, p_mid, ops)
        balance = tn.network_residual(tn.network(cfg.thermal), THETA * theta[:, :n],
                                      THETA * theta[:, 1:], heat, h, h_next, ops)
        eq(ops.flat(balance / BALANCE), 6 * n)
        self.initial.nlp_rows(theta, n, eq)
        # F_dc and the battery (20), (23)-(26)
        f_dc = mt.dc_force(mot.count, f_m, ops.colsum(p_loss), dtds_si, ops)
        f_b = bt.terminal_force(bat, f_dc, dtds)
        eq(bt.energy_step(cell, e_b[:n], e_b[1:], f_i, ops), n)
        for row in bt.open_circuit_rows(bat, e_b[:n], p_oc):
            geq(row, n)
        cone_x, cone_y, cone_z = bt.internal_cone(f_i, f_b, ops.mul(dtds_si, p_oc))
        geq(ops.mul(cone_x, cone_y) - cone_z ** 2, n)
        geq(cone_x, n)
        return ops.concat(rows), lo, hi

    def _heat(self, dtds_si, theta, p_loss, p_mid, ops):
        """The step times (h, h+) [s] and each cell's heat per motor [J], (6, N)
        (``models.thermal.cell_heat_J``)."""
        h, h_next = tn.step_times(self.track.cell_m, dtds_si, ops.shift(dtds_si), ops)
        heat = tn.cell_heat_J(theta[:, :-1], LOSS * p_loss, ops.shift(LOSS * p_loss), h,
                              h_next, self.averaged, LOSS * self._spread(p_mid, ops), ops)
        return h, h_next, heat

    def _spread(self, p_mid, ops):
        """The averaged cells' midpoint losses (6, M) on the whole grid (6, N), 0 elsewhere."""
        n = self.track.n_points
        full = ca.SX.zeros(6, n) if ops is CASADI else np.zeros((6, n))
        if self.cells:
            full[:, self.cells] = p_mid
        return full

    def _bounds(self):
        cfg, lay, n = self.cfg, self.layout, self.track.n_points
        th = cfg.thermal
        lbx, ubx = np.full(lay.size, -np.inf), np.full(lay.size, np.inf)

        def put(name, lower, upper):
            lay.put(lbx, name, lower)
            lay.put(ubx, name, upper)

        lay.put(lbx, "dtds", FLOOR)
        lay.put(lbx, "v", FLOOR)
        put("E_kin", 0.0, vh.kinetic_cap(cfg.mass_kg, self.v_max))                  # (7)
        self.transmission.nlp_bounds(put)                                           # (10)
        lay.put(ubx, "theta", np.repeat(tn.planning_limits_degC(th)[:, None] / THETA,  # (18)
                                        n + 1, axis=1))
        start = self.initial.nlp_start_bounds(th.coolant_temperature_degC / THETA)  # (19)
        if start is not None:
            i, _ = lay.entries["theta"]
            lbx[i:i + 6] = ubx[i:i + 6] = start
        lay.put(lbx, "P_loss", 0.0)
        lay.put(lbx, "P_mid", 0.0)
        i, _ = lay.entries["E_b"]
        lbx[i] = ubx[i] = cfg.battery.energy_budget_J / ENERGY                      # (26)
        lbx[i + n] = 0.0
        lay.put(lbx, "P_oc", FLOOR)
        return lbx, ubx

    def _objective(self, x):
        """Problem 3's objective (symbolic): lap time and the same tie-break prices."""
        cfg, lay, cell = self.cfg, self.layout, self.track.cell_m
        dtds, e_kin, e_b, theta, p_loss, p_mid = (
            lay.get(x, k) for k in ("dtds", "E_kin", "E_b", "theta", "P_loss", "P_mid"))
        n = self.track.n_points
        heat = self._heat(dtds * LETHARGY, theta, p_loss, p_mid, CASADI)[2]
        heat_mj = cfg.motor.count / ENERGY * ca.sum1(ca.sum2(heat))
        return (vh.lap_time(cell, LETHARGY * dtds, CASADI)
                + cfg.solver.energy_weight_s_per_MJ * (e_b[0] - e_b[n])
                + cfg.solver.loss_weight_s_per_MJ * heat_mj + KINETIC_PRICE * ca.sum1(e_kin))

    # ---- start points -----------------------------------------------------------------------
    def set_bounds(self, cfg: Config) -> None:
        """Solve from now on with ``cfg``, which may differ from the problem's configuration
        only in what Problem 1 holds as bounds (``BOUND_KEYS``: the energy budget (26), the
        node limits (18) and their margins): the functions and their derivatives stay, so
        the frontier solves each point from its neighbour's solution with this one problem."""
        mine, theirs = (dict(iter_values(c)) for c in (self.cfg, cfg))
        other = sorted(k for k in mine.keys() | theirs.keys()
                       if mine.get(k) != theirs.get(k) and not k.startswith(BOUND_KEYS))
        if other:
            raise ValueError(f"Problem 1's functions depend on {', '.join(other)}: build "
                             "another problem")
        self.cfg = cfg
        self.lbx, self.ubx = self._bounds()

    def start_from(self, sol: OCPSolution) -> np.ndarray:
        """Scaled decision vector of a convex solution (Algorithm 1's)."""
        p, lay, cfg = sol.profile, self.layout, self.cfg
        x = np.zeros(lay.size)
        lay.put(x, "dtds", p.dtds_spm / LETHARGY)
        lay.put(x, "v", p.v_mps / SPEED)
        lay.put(x, "E_kin", np.minimum(vh.kinetic_cap(cfg.mass_kg, p.v_mps),
                                       vh.kinetic_cap(cfg.mass_kg, self.v_max)))
        lay.put(x, "F_m", p.F_m_N / FORCE)
        lay.put(x, "gamma", p.gamma)
        lay.put(x, "gamma_max", self.transmission.nlp_gamma_max(sol.design_ratio))
        lay.put(x, "theta", p.theta_degC / THETA)
        lay.put(x, "P_loss", p.node_losses_W / LOSS)
        lay.put(x, "P_mid", p.midpoint_losses_W[:, self.cells] / LOSS)
        self._put_battery(x, sol)
        return x

    def _put_battery(self, x: np.ndarray, sol: OCPSolution) -> None:
        """The battery's variables of ``x`` from ``sol``'s (exact) battery, in place."""
        p, lay, cfg = sol.profile, self.layout, self.cfg
        lay.put(x, "F_i", p.F_i_N / FORCE)
        e_b = np.append(p.E_b_J, cfg.battery.energy_budget_J - sol.energy_used_J)
        lay.put(x, "E_b", e_b / ENERGY)
        lay.put(x, "P_oc", bt.open_circuit_power_W(cfg, p.E_b_J) / POWER)

    def carried(self, x: np.ndarray) -> np.ndarray | None:
        """The lap ``x`` (a solution under other bounds, ``set_bounds``) under this problem's
        bounds: its motion, losses and temperatures kept, its battery run again from this
        budget (the state of energy changes the battery's losses); None if that breaks any
        row or bound. Where the other bound did not bind, such a lap is this problem's
        optimum too: a smaller budget or limit only removes laps, and this one is still
        there, as fast as the best of the larger set."""
        y = np.array(x, dtype=float)
        self._put_battery(y, self.to_solution(y))
        return y if self.max_violation(y) <= MAX_VIOLATION else None

    def ones(self) -> np.ndarray:
        """Every scaled variable at one (clipped into its bounds): the thesis' cold start."""
        return np.clip(np.ones(self.layout.size), self.lbx, self.ubx)

    # ---- solving ----------------------------------------------------------------------------
    def _solver(self, warm: bool, cpu_limit_s: float | None = None):
        key = (warm, cpu_limit_s)
        if key not in self._solvers:
            opts = dict(self._opts)
            if cpu_limit_s is not None:
                opts["ipopt.max_cpu_time"] = float(cpu_limit_s)
            if warm:
                opts.update({"ipopt.warm_start_init_point": "yes", "ipopt.mu_init": 1e-6,
                             "ipopt.warm_start_bound_push": 1e-9,
                             "ipopt.warm_start_mult_bound_push": 1e-9,
                             "ipopt.bound_push": 1e-9})
            t0 = time.perf_counter()
            self._solvers[key] = ca.nlpsol("problem1", "ipopt",
                                           {"x": self._x, "f": self._f, "g": self._g}, opts)
            self.setup_time_s += time.perf_counter() - t0
        return self._solvers[key]

    def solve(self, x0: np.ndarray, warm: bool = True, cpu_limit_s: float | None = None,
              multipliers: NLPResult | None = None) -> NLPResult:
        """IPOPT from ``x0`` (scaled); ``multipliers``: a solved neighbour whose multipliers
        start this solve too (with its x they make a warm start of a few iterations)."""
        solver = self._solver(warm, cpu_limit_s)
        start = {} if multipliers is None or multipliers.lam_x is None else dict(
            lam_x0=multipliers.lam_x, lam_g0=multipliers.lam_g)
        t0 = time.perf_counter()
        out = solver(x0=x0, lbx=self.lbx, ubx=self.ubx, lbg=self.lbg, ubg=self.ubg, **start)
        solve_time = time.perf_counter() - t0
        stats = solver.stats()
        word = str(stats.get("return_status", "unknown"))
        status = SUCCESS.get(word, ITERATION_LIMIT.get(word, 2))
        x = np.asarray(out["x"]).ravel()
        viol = self.max_violation(x)
        if status == 0 and viol > MAX_VIOLATION:
            status, word = 2, f"{word} (but constraint violation {viol:.1e})"
        dtds, dtds0 = (LETHARGY * self.layout.get(y, "dtds") for y in (x, x0))
        lap = float(vh.lap_time(self.track.cell_m, dtds))
        dv = float(np.max(np.abs(1.0 / dtds - 1.0 / dtds0)))
        lam_x, lam_g = (np.asarray(out[k]).ravel() for k in ("lam_x", "lam_g"))
        solution = None
        if status == 0:
            solution = dataclasses.replace(self.to_solution(x),
                                           sensitivities=self.sensitivities(x, lam_x, lam_g))
        return NLPResult(status=status, return_status=word,
                         iterations=int(stats.get("iter_count", 0)), lap_time_s=lap,
                         setup_time_s=self.setup_time_s, solve_time_s=solve_time,
                         max_dv_mps=dv, max_violation=viol, x=x, solution=solution,
                         lam_x=lam_x, lam_g=lam_g)

    def sensitivities(self, x: np.ndarray, lam_x: np.ndarray, lam_g: np.ndarray
                      ) -> Sensitivities:
        """What the energy budget, the node limits, the power limit and v_max(s) are worth at
        IPOPT's optimum ``x``, from its multipliers (a bound's: d objective / d bound =
        -lam_x; a row g >= 0 given slack delta: d objective / d delta = lam_g): the speed
        free, so the exact first-order sensitivities of Problem 1."""
        lay, n = self.layout, self.track.n_points
        i, _ = lay.entries["E_b"]
        first = 1 if self.initial.nlp_start_bounds(0.0) is not None else 0  # theta(0) fixed
        return sensitivities_of(
            self.cfg, self.track.cell_m, self.v_max, energy=-float(lam_x[i]),
            unused_J=float(lay.get(x, "E_b")[-1]) * ENERGY,
            limit=-np.sum(lay.get(lam_x, "theta")[:, first:], axis=1),
            hottest_degC=np.max(lay.get(x, "theta")[:, first:], axis=1) * THETA,
            power=lam_g[self.power_g].reshape(-1, n).sum(axis=0), dtds=lay.get(x, "dtds"),
            cap=-lay.get(lam_x, "E_kin"))

    # ---- checking and results ---------------------------------------------------------------
    def residuals(self, x: np.ndarray) -> np.ndarray:
        """Violation of every row of Problem 1 and of every bound (>= 0 each; 0 = satisfied),
        evaluated with numpy (no CasADi)."""
        g, lo, hi = self._constraints(x, NUMPY)
        g = np.asarray(g, dtype=float)
        lo, hi = np.concatenate(lo), np.concatenate(hi)
        rows = np.maximum(lo - g, 0.0) + np.maximum(g - hi, 0.0)
        bounds = np.maximum(self.lbx - x, 0.0) + np.maximum(x - self.ubx, 0.0)
        return np.concatenate([rows, bounds])

    def max_violation(self, x: np.ndarray) -> float:
        return float(np.max(self.residuals(x)))

    def to_solution(self, x: np.ndarray) -> OCPSolution:
        """An OCPSolution (SI profile) of a decision vector, battery reported exactly."""
        lay, cfg, tr = self.layout, self.cfg, self.track
        get = lambda name: lay.get(x, name)          # noqa: E731
        d = get("dtds") * LETHARGY
        v = 1.0 / d
        gam = get("gamma")
        f_dc = mt.dc_force(cfg.motor.count, get("F_m"), get("P_loss").sum(axis=0), d)
        f_b = bt.terminal_force(cfg.battery, f_dc, get("dtds")) * FORCE
        p_i, e_b = bt.discharge(cfg, f_b * v, d * tr.cell_m, soe_dependent=True)
        prof = Profile(s_m=tr.s_m.copy(), cell_m=tr.cell_m, dtds_spm=d, v_mps=v,
                       v_max_mps=self.v_max,
                       E_kin_J=get("E_kin") * ENERGY, F_m_N=get("F_m") * FORCE, gamma=gam,
                       omega_m_radps=mt.wheel_ratio(cfg, gam) * v, F_dc_N=f_dc * FORCE,
                       F_b_N=f_b, F_i_N=p_i / v, E_b_J=e_b[:-1],
                       theta_degC=get("theta") * THETA, node_losses_W=get("P_loss") * LOSS,
                       averaged=self.averaged,
                       midpoint_losses_W=self._spread(get("P_mid"), NUMPY) * LOSS)
        design = self.transmission.nlp_design(gam, get("gamma_max")[0])
        return OCPSolution(lap_time_s=float(vh.lap_time(tr.cell_m, d)), design_ratio=design,
                           energy_used_J=float(e_b[0] - e_b[-1]), profile=prof,
                           stats=SolveStats(status="nlp", iterations=0, build_time_s=0.0,
                                            compile_time_s=0.0, solver_time_s=0.0,
                                            wall_time_s=0.0))
