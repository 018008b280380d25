"""Problem 1 (thesis II-F): the full nonlinear problem in CasADi, solved with IPOPT (MUMPS).

The same grid, the same scaled variables and the same constraints as Problem 3 in ``ocp``,
but with the speed free: the motor speed (9), the node losses (16), the thermal network (17)
and the battery (24) are evaluated at the solution's own speed instead of a given vbar, which
makes them nonlinear. The objective is Problem 3's (lap time plus the same vanishing prices),
so that the two are comparable. Exact first and second derivatives come from CasADi (SX).

IPOPT is started from Algorithm 1's solution (the thesis' recommendation); ``cold_start``
starts every scaled variable at one instead, to show the fragility the thesis reports.
``residuals`` re-evaluates every constraint of Problem 1 in numpy, independently of CasADi.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from lap_planner.core.models import thermal as tn
from lap_planner.core.models.powertrain import battery_discharge, open_circuit_power_W
from lap_planner.core.ocp import (ENERGY, FORCE, KINETIC_PRICE, LETHARGY, LOSS, SPEED, THETA,
                                  OCPSolution, Profile)
from lap_planner.core.params import NODE_NAMES, Config, GRAVITY_MPS2
from lap_planner.core.track import Track

SUCCESS = {"Solve_Succeeded": 0, "Solved_To_Acceptable_Level": 0}
ITERATION_LIMIT = {"Maximum_Iterations_Exceeded": 1, "Maximum_CpuTime_Exceeded": 1}


@dataclass
class _Layout:
    """Slices of the decision vector: name -> (start, shape)."""

    entries: dict = field(default_factory=dict)
    size: int = 0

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


class _NumpyOps:
    """The array operations the model needs, on numpy arrays (vectors are 1-D)."""

    cat = staticmethod(np.concatenate)
    ones = staticmethod(np.ones)

    @staticmethod
    def hcat(*parts):
        return np.concatenate(parts, axis=1)

    @staticmethod
    def row(mat, i, stop=None):
        return mat[i, :stop]

    @staticmethod
    def tile_rows(vec, k):
        return np.repeat(vec[None, :], k, axis=0)

    @staticmethod
    def const_cols(vec, n):
        return np.repeat(np.asarray(vec)[:, None], n, axis=1)

    @staticmethod
    def matmul(a, x):
        return a @ x

    @staticmethod
    def flat(mat):
        return mat.ravel(order="F")

    @staticmethod
    def colsum(mat):
        return mat.sum(axis=0)


class _CasadiOps:
    """The same operations on CasADi SX (vectors are columns)."""

    ones = staticmethod(ca.DM.ones)
    hcat = staticmethod(ca.horzcat)
    flat = staticmethod(ca.vec)

    @staticmethod
    def cat(parts):
        return ca.vertcat(*parts)

    @staticmethod
    def row(mat, i, stop=None):
        return mat[i, :stop].T

    @staticmethod
    def tile_rows(vec, k):
        return ca.repmat(vec.T, k, 1)

    @staticmethod
    def const_cols(vec, n):
        return ca.repmat(ca.DM(vec), 1, n)

    @staticmethod
    def matmul(a, x):
        return ca.mtimes(ca.DM(a), x)

    @staticmethod
    def colsum(mat):
        return ca.sum1(mat).T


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


class Problem1:
    """Problem 1 for one track, configuration and thermal scenario."""

    def __init__(self, track: Track, cfg: Config, initial: str, v_max_mps: np.ndarray):
        if initial not in ("cold-start", "long-run"):
            raise ValueError(f"unknown thermal scenario {initial!r}")
        t0 = time.perf_counter()
        self.track, self.cfg, self.initial, self.v_max = track, cfg, initial, v_max_mps
        n = track.n_points
        lay = _Layout()
        for name, shape in (("d", (n,)), ("u", (n,)), ("e", (n,)), ("fm", (n,)),
                            ("gamma", (n,)), ("gmax", (1,)), ("theta", (6, n + 1)),
                            ("ploss", (6, n)), ("fi", (n,)), ("eb", (n + 1,)),
                            ("poc", (n,))):
            lay.add(name, shape)
        self.layout = lay
        x = ca.SX.sym("x", lay.size)
        g, lbg, ubg = self._constraints(x, _CasadiOps)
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
    def _constraints(self, x, m):
        """Rows g(x) with bounds; ``m`` is _CasadiOps (symbolic) or _NumpyOps (checking)."""
        cfg, tr, lay = self.cfg, self.track, self.layout
        n, ds = tr.n_points, tr.ds_m
        veh, mot, th, bat = cfg.vehicle, cfg.motor, cfg.thermal, cfg.battery
        get = lambda name: lay.get(x, name)          # noqa: E731
        d, u, e, fm, gam = get("d"), get("u"), get("e"), get("fm"), get("gamma")
        theta, ploss, fi, eb, poc = get("theta"), get("ploss"), get("fi"), get("eb"), \
            get("poc")
        rows, lo, hi = [], [], []

        def geq(expr, size):                          # expr >= 0
            rows.append(expr)
            lo.append(np.zeros(size))
            hi.append(np.full(size, np.inf))

        def eq(expr, size):                           # expr == 0
            rows.append(expr)
            lo.append(np.zeros(size))
            hi.append(np.zeros(size))

        lethargy_si = d * LETHARGY
        v_si = u * SPEED
        # (2), (3)
        geq(d * u - 1.0 / (LETHARGY * SPEED), n)
        geq(e - 0.5 * cfg.mass_kg * SPEED ** 2 / ENERGY * u ** 2, n)
        # (4), (5), (6), (11)
        aero = veh.drag_coefficient * veh.frontal_area_m2 * veh.air_density_kgpm3 / cfg.mass_kg
        grade = tr.grade_rad
        static = cfg.mass_kg * GRAVITY_MPS2 * (np.sin(grade) + veh.rolling_resistance
                                               * np.cos(grade))
        e_next = m.cat([e[1:], e[:1]])
        f_p = (e_next - e) * ENERGY / (ds * FORCE) + aero * ENERGY / FORCE * e + static / FORCE
        eta = cfg.drivetrain_efficiency
        geq(eta * fm - f_p, n)
        geq(fm / eta - f_p, n)
        # (10)
        if cfg.is_cvt:
            gmax = get("gmax")
            cov = cfg.transmission.cvt.coverage
            geq(gmax[0] - gam, n)
            geq(gam - gmax[0] / cov, n)
        else:
            eq(gam[1:] - gam[:-1], n - 1)
        # (12)-(14)
        r = veh.final_drive_ratio / veh.wheel_radius_m
        torque = mot.count * mot.max_torque_Nm * r / FORCE * gam
        power = mot.count * (mot.power_limit_c1_Nm * r / FORCE * gam
                             + mot.power_limit_c2_W * LETHARGY / FORCE * d)
        geq(torque - fm, n)
        geq(torque + fm, n)
        geq(power - fm, n)
        geq(power + fm, n)
        geq(mot.max_speed_radps * LETHARGY * d - gam * r, n)
        # (9), (16): losses at the solution's own speed
        w = gam * r * v_si / tn.OMEGA_REF_RADPS
        p = fm * FORCE * v_si / (mot.count * tn.POWER_REF_W)
        for i, node in enumerate(NODE_NAMES):
            q = th.losses.matrix(node) / LOSS
            feats = [m.ones(n), w, p, m.row(theta, i, n)][:q.shape[0]]
            quad = 0
            for a in range(q.shape[0]):
                for b in range(q.shape[0]):
                    if q[a, b] != 0.0:
                        quad = quad + q[a, b] * feats[a] * feats[b]
            geq(m.row(ploss, i) - quad, n)
        # (17) with 1/v -> dt/ds, trapezoid; (19)
        cap = tn.capacities(th)
        kmat = tn.conductance_matrix(th)
        heat = tn.coolant_vector(th)
        leth6 = m.tile_rows(lethargy_si, 6)
        leth6_next = m.hcat(leth6[:, 1:], leth6[:, :1])
        loss_next = m.hcat(ploss[:, 1:], ploss[:, :1])
        heat6 = m.const_cols(heat, n)
        now = (LOSS * ploss - THETA * m.matmul(kmat, theta[:, :n]) + heat6) * leth6
        nxt = (LOSS * loss_next - THETA * m.matmul(kmat, theta[:, 1:]) + heat6) * leth6_next
        bal = 1e-3 * THETA * m.const_cols(cap, n) * (theta[:, 1:] - theta[:, :n]) \
            - 1e-3 * 0.5 * ds * (now + nxt)
        eq(m.flat(bal), 6 * n)
        if self.initial == "long-run":
            eq(theta[:, 0] - theta[:, n], 6)
        # F_dc and the battery (20), (23)-(26)
        total = m.colsum(ploss)
        f_dc = fm + total * mot.count * LOSS / FORCE * lethargy_si
        f_b = f_dc + bat.aux_power_W * LETHARGY / FORCE * d
        eq(eb[1:] - eb[:n] + ds * FORCE / ENERGY * fi, n)
        for a_k, c_k in zip(bat.soe.poc_slope_WpJ, bat.soe.poc_intercept_W):
            geq(a_k * eb[:n] + c_k / 1e6 - poc, n)
        geq((fi - f_b) * 1e3 * lethargy_si * poc - fi ** 2, n)
        geq(fi - f_b, n)
        return m.cat(rows), lo, hi

    def _bounds(self):
        cfg, lay, n = self.cfg, self.layout, self.track.n_points
        th = cfg.thermal
        lbx, ubx = np.full(lay.size, -np.inf), np.full(lay.size, np.inf)
        lay.put(lbx, "d", 1e-3)
        lay.put(lbx, "u", 1e-3)
        lay.put(lbx, "e", 0.0)
        lay.put(ubx, "e", 0.5 * cfg.mass_kg * self.v_max ** 2 / ENERGY)             # (7)
        t = cfg.transmission
        fixed, lo, hi = ((t.cvt.gear_ratio_max, t.cvt.gear_ratio_max_min,
                          t.cvt.gear_ratio_max_max) if cfg.is_cvt
                         else (t.fgt.gear_ratio, t.fgt.gear_ratio_min, t.fgt.gear_ratio_max))
        if fixed is not None:
            lo = hi = fixed
        ratio = "gmax" if cfg.is_cvt else "gamma"     # the design ratio (10)
        lay.put(lbx, ratio, lo)
        lay.put(ubx, ratio, hi)
        if not cfg.is_cvt:
            lay.put(lbx, "gmax", 0.0)                  # unused by the FGT
            lay.put(ubx, "gmax", 0.0)
        limits = np.repeat(tn.limits_degC(th)[:, None] / THETA, n + 1, axis=1)       # (18)
        lay.put(ubx, "theta", limits)
        if self.initial == "cold-start":                                            # (19)
            start, _ = lay.entries["theta"]
            lbx[start:start + 6] = ubx[start:start + 6] = th.coolant_temperature_degC / THETA
        lay.put(lbx, "ploss", 0.0)
        start, _ = lay.entries["eb"]
        lbx[start] = ubx[start] = cfg.battery.energy_budget_J / ENERGY              # (26)
        lbx[start + n] = 0.0
        lay.put(lbx, "poc", 1e-3)
        return lbx, ubx

    def _objective(self, x):
        """Problem 3's objective (symbolic): lap time and the same tie-break prices."""
        cfg, lay, ds = self.cfg, self.layout, self.track.ds_m
        d, e, eb, ploss = lay.get(x, "d"), lay.get(x, "e"), lay.get(x, "eb"), lay.get(x, "ploss")
        n = self.track.n_points
        heat_mj = ds * LOSS / ENERGY * cfg.motor.count * ca.dot(_CasadiOps.colsum(ploss),
                                                                d * LETHARGY)
        return (ds * LETHARGY * ca.sum1(d) + cfg.solver.energy_weight_s_per_MJ * (eb[0] - eb[n])
                + cfg.solver.loss_weight_s_per_MJ * heat_mj + KINETIC_PRICE * ca.sum1(e))

    # ---- start points -----------------------------------------------------------------------
    def start_from(self, sol: OCPSolution) -> np.ndarray:
        """Scaled decision vector of a convex solution (Algorithm 1's)."""
        p, lay, cfg = sol.profile, self.layout, self.cfg
        x = np.zeros(lay.size)
        lay.put(x, "d", p.dtds_spm / LETHARGY)
        lay.put(x, "u", p.v_mps / SPEED)
        lay.put(x, "e", np.minimum(0.5 * cfg.mass_kg * p.v_mps ** 2, 0.5 * cfg.mass_kg
                                   * self.v_max ** 2) / ENERGY)
        lay.put(x, "fm", p.F_m_N / FORCE)
        lay.put(x, "gamma", p.gamma)
        lay.put(x, "gmax", sol.design_ratio if cfg.is_cvt else 0.0)
        lay.put(x, "theta", p.theta_degC / THETA)
        lay.put(x, "ploss", p.node_losses_W / LOSS)
        lay.put(x, "fi", p.F_i_N / FORCE)
        eb = np.append(p.E_b_J, cfg.battery.energy_budget_J - sol.energy_used_J)
        lay.put(x, "eb", eb / ENERGY)
        lay.put(x, "poc", open_circuit_power_W(cfg, p.E_b_J) / 1e6)
        return x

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

    def solve(self, x0: np.ndarray, warm: bool = True,
              cpu_limit_s: float | None = None) -> NLPResult:
        solver = self._solver(warm, cpu_limit_s)
        t0 = time.perf_counter()
        out = solver(x0=x0, lbx=self.lbx, ubx=self.ubx, lbg=self.lbg, ubg=self.ubg)
        solve_time = time.perf_counter() - t0
        stats = solver.stats()
        word = str(stats.get("return_status", "unknown"))
        status = SUCCESS.get(word, ITERATION_LIMIT.get(word, 2))
        x = np.asarray(out["x"]).ravel()
        viol = self.max_violation(x)
        if status == 0 and viol > 1e-6:
            status, word = 2, f"{word} (but constraint violation {viol:.1e})"
        lap = float(self.track.ds_m * LETHARGY * np.sum(self.layout.get(x, "d")))
        v0 = self.layout.get(x0, "d")
        dv = float(np.max(np.abs(1.0 / (LETHARGY * self.layout.get(x, "d"))
                                 - 1.0 / (LETHARGY * v0))))
        return NLPResult(status=status, return_status=word,
                         iterations=int(stats.get("iter_count", 0)), lap_time_s=lap,
                         setup_time_s=self.setup_time_s, solve_time_s=solve_time,
                         max_dv_mps=dv, max_violation=viol, x=x,
                         solution=self.to_solution(x) if status == 0 else None)

    # ---- checking and results ---------------------------------------------------------------
    def residuals(self, x: np.ndarray) -> np.ndarray:
        """Violation of every row of Problem 1 and of every bound (>= 0 each; 0 = satisfied),
        evaluated with numpy (no CasADi)."""
        g, lo, hi = self._constraints(x, _NumpyOps)
        g = np.asarray(g, dtype=float)
        lo, hi = np.concatenate(lo), np.concatenate(hi)
        rows = np.maximum(lo - g, 0.0) + np.maximum(g - hi, 0.0)
        bounds = np.maximum(self.lbx - x, 0.0) + np.maximum(x - self.ubx, 0.0)
        return np.concatenate([rows, bounds])

    def max_violation(self, x: np.ndarray) -> float:
        return float(np.max(self.residuals(x)))

    def to_solution(self, x: np.ndarray) -> OCPSolution:
        """An OCPSolution (SI profile) of a decision vector, battery reported exactly."""
        from lap_planner.core.ocp import SolveStats
        lay, cfg, tr = self.layout, self.cfg, self.track
        d = lay.get(x, "d") * LETHARGY
        v = 1.0 / d
        gam = lay.get(x, "gamma")
        f_m = lay.get(x, "fm") * FORCE
        ploss = lay.get(x, "ploss") * LOSS
        r = cfg.vehicle.final_drive_ratio / cfg.vehicle.wheel_radius_m
        f_dc = f_m + ploss.sum(axis=0) * cfg.motor.count * d
        f_b = f_dc + cfg.battery.aux_power_W * d
        p_i, e_b = battery_discharge(cfg, f_b * v, d * tr.ds_m, soe_dependent=True)
        prof = Profile(s_m=tr.s_m.copy(), dtds_spm=d, v_mps=v, v_max_mps=self.v_max,
                       E_kin_J=lay.get(x, "e") * ENERGY, F_m_N=f_m, gamma=gam,
                       omega_m_radps=gam * r * v, F_dc_N=f_dc, F_b_N=f_b, F_i_N=p_i / v,
                       E_b_J=e_b[:-1], theta_degC=lay.get(x, "theta") * THETA,
                       node_losses_W=ploss)
        design = float(lay.get(x, "gmax")[0]) if cfg.is_cvt else float(gam[0])
        return OCPSolution(lap_time_s=float(np.sum(d) * tr.ds_m), design_ratio=design,
                           energy_used_J=float(e_b[0] - e_b[-1]), profile=prof,
                           stats=SolveStats(status="nlp", iterations=0, build_time_s=0.0,
                                            compile_time_s=0.0, solver_time_s=0.0,
                                            wall_time_s=0.0))
