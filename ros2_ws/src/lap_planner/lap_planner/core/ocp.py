"""The convex lap-time problems as SOCPs in CVXPY, built from small composable blocks.

Discretisation: N nodes s_i = i*ds on the closed lap (node N is node 0). States and inputs
live on the nodes; the kinetic energy is integrated with forward Euler,
E_kin[i+1] - E_kin[i] = ds * (F_p[i] - F_d[i]), and the lap closes by construction (8).
The objective (1) is sum_i ds * dt/ds[i].

Problem 2 (thesis II-F) is the composition of these blocks:

============================  ==============================================================
block                         thesis equations
============================  ==============================================================
``lethargy``                  (1), (2)           dt/ds * v >= 1
``kinetics``                  (3), (4), (5), (7), (8)
``drivetrain``                (6), (11)          F_p <= min(eta F_m, F_m / eta)
``fgt_ratio``/``cvt_ratio``   (10)               gamma_1, or gamma in [gamma_max/c, gamma_max]
``motor_limits``              (12), (13), (14)
``motor_losses``              (15)               speed-independent quadratic losses
``battery``                   (20), (21)         F_b = F_dc + P_aux dt/ds; quadratic losses
``energy_budget``             (25), (26)         sum ds F_i <= E_b0 (E_b(S) >= 0)
============================  ==============================================================

The thesis writes (26) as E_b(S) = 0; we use E_b(S) >= 0, which is the same at the optimum
whenever energy binds and keeps the relaxations meaningful when it does not.
(21) is written with alpha_b * F_b^2 on the right, the force form of P_i = P_b + alpha_b P_b^2.

Scaling (DESIGN.md section 1): the solver sees dt/ds in s/km, v in 10 m/s, energies in MJ and
forces in kN, so that every coefficient is O(1e-2 .. 1e2).

Each block reads the quantities it needs from ``Builder.q`` and adds its own; the variant of a
problem is chosen once, by listing blocks (see ``PROBLEM2``), never by flags inside blocks.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable, Sequence

import cvxpy as cp
import numpy as np

from lap_planner.core.errors import InfeasibleError, SolveError
from lap_planner.core.params import GRAVITY_MPS2, Config
from lap_planner.core.track import Track, max_speed_profile

# scaled unit of each quantity, in SI
LETHARGY = 1e-3     # s/m per unit (s/km)
SPEED = 10.0        # m/s per unit
ENERGY = 1e6        # J per unit (MJ)
FORCE = 1e3         # N per unit (kN)


@dataclass
class Builder:
    """Collects variables, quantities and constraints of one SOCP.

    ``q`` maps a quantity name to a CVXPY expression in scaled units (see module docstring).
    """

    track: Track
    cfg: Config
    v_max_mps: np.ndarray
    q: dict = field(default_factory=dict)
    constraints: list = field(default_factory=list)
    objective_terms: list = field(default_factory=list)

    @property
    def n(self) -> int:
        return self.track.n_points

    @property
    def ds(self) -> float:
        return self.track.ds_m

    @property
    def mass(self) -> float:
        return self.cfg.mass_kg


def rotated_cone(x, y, z) -> cp.Constraint:
    """Element-wise x * y >= z^2 with x, y >= 0, as one vectorised second-order cone."""
    return cp.SOC(x + y, cp.vstack([2 * z, x - y]), axis=0)


# --------------------------------------------------------------------------------------------
# Blocks
# --------------------------------------------------------------------------------------------

def lethargy(b: Builder) -> None:
    """(1), (2): lethargy d [s/km] and speed u [10 m/s] with d * u >= 1 (in SI)."""
    d = cp.Variable(b.n, name="dtds")          # d, u >= 0 follow from the cone
    u = cp.Variable(b.n, name="v")
    b.q.update(dtds=d, v=u)
    b.constraints.append(rotated_cone(d, u, np.full(b.n, np.sqrt(1.0 / (LETHARGY * SPEED)))))
    b.objective_terms.append(b.ds * LETHARGY * cp.sum(d))


def kinetics(b: Builder) -> None:
    """(3)-(5), (7), (8): kinetic energy e [MJ]; provides the propulsion force F_p [kN]."""
    e = cp.Variable(b.n, name="E_kin")         # e >= 0 follows from the cone (3)
    u = b.q["v"]
    k = 0.5 * b.mass * SPEED ** 2 / ENERGY                   # e >= k u^2
    b.constraints += [
        e <= 0.5 * b.mass * b.v_max_mps ** 2 / ENERGY,       # (7)
        cp.SOC(e + 1, cp.vstack([2 * np.sqrt(k) * u, e - 1]), axis=0),   # (3)
    ]
    veh, grade = b.cfg.vehicle, b.track.grade_rad
    aero = veh.drag_coefficient * veh.frontal_area_m2 * veh.air_density_kgpm3 / b.mass
    static = b.mass * GRAVITY_MPS2 * (np.sin(grade) + veh.rolling_resistance * np.cos(grade))
    drag = aero * ENERGY / FORCE * e + static / FORCE        # (5) in kN
    e_next = cp.hstack([e[1:], e[:1]])                       # (8): node N is node 0
    b.q.update(E_kin=e, F_p=(e_next - e) * ENERGY / (b.ds * FORCE) + drag)   # (4)


def drivetrain(b: Builder) -> None:
    """(6), (11) with one EM-to-wheel efficiency eta = eta_gb * eta_fd."""
    eta, f_p, f_m = b.cfg.drivetrain_efficiency, b.q["F_p"], b.q["F_m"]
    b.constraints += [f_p <= eta * f_m, f_p <= f_m / eta]


def _design_ratio(b: Builder, value, lo: float, hi: float, name: str):
    if value is not None:
        return cp.Constant(float(value))
    g = cp.Variable(name=name)
    b.constraints += [g >= lo, g <= hi]
    return g


def fgt_ratio(b: Builder) -> None:
    """(10), FGT: one ratio gamma_1 (a design variable unless fixed in the config)."""
    f = b.cfg.transmission.fgt
    g = _design_ratio(b, f.gear_ratio, f.gear_ratio_min, f.gear_ratio_max, "gamma_1")
    b.q.update(gamma=g, design_ratio=g)


def cvt_ratio(b: Builder) -> None:
    """(10), CVT: gamma(s) in [gamma_max / c_gamma, gamma_max], gamma_max a design variable."""
    c = b.cfg.transmission.cvt
    g_max = _design_ratio(b, c.gear_ratio_max, c.gear_ratio_max_min, c.gear_ratio_max_max,
                          "gamma_max")
    g = cp.Variable(b.n, name="gamma")
    b.constraints += [g <= g_max, g >= g_max / c.coverage]
    b.q.update(gamma=g, design_ratio=g_max)


def motor_limits(b: Builder) -> None:
    """(12)-(14) for ``motor.count`` motors; provides the motor force F_m [kN]."""
    mot, veh = b.cfg.motor, b.cfg.vehicle
    f_m = cp.Variable(b.n, name="F_m")
    g, d = b.q["gamma"], b.q["dtds"]
    r = veh.final_drive_ratio / veh.wheel_radius_m             # omega_m = gamma * r * v
    torque = mot.count * mot.max_torque_Nm * r / FORCE * g
    power = mot.count * (mot.power_limit_c1_Nm * r / FORCE * g
                         + mot.power_limit_c2_W * LETHARGY / FORCE * d)
    b.constraints += [f_m <= torque, -f_m <= torque,                          # (12)
                      f_m <= power, -f_m <= power,                            # (13)
                      g * r <= mot.max_speed_radps * LETHARGY * d]            # (14)
    b.q["F_m"] = f_m


def _quadratic_loss(b: Builder, name: str, base, alpha_perW: float):
    """F_out = base + alpha * F^2 * v in force form: dt/ds * (F_out - base) >= alpha * F^2,
    with F = ``base`` (the power being converted). Returns the new variable [kN]."""
    out = cp.Variable(b.n, name=name)
    if alpha_perW > 0:
        z = np.sqrt(alpha_perW * FORCE / LETHARGY) * base
        b.constraints.append(rotated_cone(b.q["dtds"], out - base, z))
    else:
        b.constraints.append(out >= base)
    return out


def motor_losses(b: Builder) -> None:
    """(15): speed-independent motor losses; provides the DC force F_dc [kN]."""
    m = b.cfg.motor
    b.q["F_dc"] = _quadratic_loss(b, "F_dc", b.q["F_m"], m.loss_alpha_perW / m.count)


def battery(b: Builder) -> None:
    """(20), (21): terminal force F_b and internal force F_i [kN]."""
    bat = b.cfg.battery
    f_b = b.q["F_dc"] + bat.aux_power_W * LETHARGY / FORCE * b.q["dtds"]      # (20)
    b.q["F_b"] = f_b
    b.q["F_i"] = _quadratic_loss(b, "F_i", f_b, bat.loss_alpha_perW)          # (21)


def energy_budget(b: Builder) -> None:
    """(25), (26): the energy drawn over the lap does not exceed E_b0."""
    used = b.ds * FORCE / ENERGY * cp.sum(b.q["F_i"])
    b.q["energy_used"] = used
    b.constraints.append(used <= b.cfg.battery.energy_budget_J / ENERGY)
    # A tiny price on energy [s/MJ] makes the loss relaxations tight where energy does not
    # bind (otherwise the optimum is a face and the solver returns its centre, with
    # meaningless forces); it changes the lap time by far less than the solver tolerance.
    b.objective_terms.append(b.cfg.solver.energy_weight_s_per_MJ * used)


Block = Callable[[Builder], None]

# Problem 2 for each transmission: the order is the order of dependencies between blocks.
PROBLEM2: dict[str, Sequence[Block]] = {
    "fgt": (lethargy, kinetics, fgt_ratio, motor_limits, drivetrain, motor_losses, battery,
            energy_budget),
    "cvt": (lethargy, kinetics, cvt_ratio, motor_limits, drivetrain, motor_losses, battery,
            energy_budget),
}


# --------------------------------------------------------------------------------------------
# Solving and results
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Profile:
    """A solution along the grid, SI units, every array of shape (N,).

    ``v_mps`` is 1 / (dt/ds): the speed consistent with the lap time (where the motor speed
    limit binds the relaxed E_kin may exceed m v^2 / 2). ``E_b_J`` is the battery energy at
    each node before the step from it.
    """

    s_m: np.ndarray
    dtds_spm: np.ndarray
    v_mps: np.ndarray
    v_max_mps: np.ndarray
    E_kin_J: np.ndarray
    F_m_N: np.ndarray
    gamma: np.ndarray
    omega_m_radps: np.ndarray
    F_dc_N: np.ndarray
    F_b_N: np.ndarray
    F_i_N: np.ndarray
    E_b_J: np.ndarray

    @property
    def t_s(self) -> np.ndarray:
        """Time at each node [s] (0 at the line)."""
        ds = self.s_m[1] - self.s_m[0]
        return np.concatenate([[0.0], np.cumsum(self.dtds_spm[:-1] * ds)])

    @property
    def P_m_W(self) -> np.ndarray:
        return self.F_m_N * self.v_mps

    @property
    def P_b_W(self) -> np.ndarray:
        return self.F_b_N * self.v_mps


@dataclass(frozen=True)
class SolveStats:
    status: str
    iterations: int
    build_time_s: float      # building the CVXPY expressions
    compile_time_s: float    # CVXPY canonicalisation to the solver's conic form
    solver_time_s: float     # inside Clarabel
    wall_time_s: float       # whole call, including unpacking the result


@dataclass(frozen=True)
class OCPSolution:
    lap_time_s: float
    design_ratio: float       # gamma_1 (FGT) or gamma_max (CVT)
    energy_used_J: float
    profile: Profile
    stats: SolveStats


def _solver_options(cfg: Config) -> dict:
    s = cfg.solver
    return dict(solver=cp.CLARABEL, verbose=s.verbose, max_iter=s.max_iterations,
                tol_gap_abs=s.tolerance, tol_gap_rel=s.tolerance, tol_feas=s.tolerance,
                iterative_refinement_enable=s.iterative_refinement)


def solve_blocks(track: Track, cfg: Config, blocks: Sequence[Block],
                 v_max_mps: np.ndarray | None = None) -> OCPSolution:
    """Build the SOCP from ``blocks`` and solve it with Clarabel."""
    t0 = time.perf_counter()
    if v_max_mps is None:
        v_max_mps = max_speed_profile(track, cfg.vehicle, cfg.mass_kg)
    b = Builder(track=track, cfg=cfg, v_max_mps=v_max_mps)
    for block in blocks:
        block(b)
    problem = cp.Problem(cp.Minimize(cp.sum(b.objective_terms)), b.constraints)
    t1 = time.perf_counter()
    try:
        problem.solve(**_solver_options(cfg))
    except cp.error.SolverError as exc:
        raise SolveError(f"Clarabel failed on {track.name}: {exc}") from None
    t2 = time.perf_counter()
    status = problem.status
    stats = problem.solver_stats
    if status in (cp.INFEASIBLE, cp.INFEASIBLE_INACCURATE):
        raise InfeasibleError(
            f"no feasible lap on {track.name} with {cfg.transmission.type.upper()}: the energy "
            f"budget of {cfg.battery.energy_budget_J / 1e6:g} MJ (battery.energy_budget_J / "
            "--energy-mj) or another limit cannot be met; raise the budget or relax the limits")
    if status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE):
        raise SolveError(f"Clarabel stopped with status '{status}' after "
                         f"{stats.num_iters} iterations on {track.name}; raise "
                         "solver.max_iterations or loosen solver.tolerance")
    compile_time = float(getattr(problem, "compilation_time", None) or 0.0)
    solution = _extract(b, v_max_mps)
    return OCPSolution(
        lap_time_s=solution[0], design_ratio=solution[1], energy_used_J=solution[2],
        profile=solution[3],
        stats=SolveStats(status=status, iterations=int(stats.num_iters or 0),
                         build_time_s=t1 - t0, compile_time_s=compile_time,
                         solver_time_s=float(stats.solve_time or 0.0),
                         wall_time_s=time.perf_counter() - t0))


def _extract(b: Builder, v_max_mps: np.ndarray):
    def val(name):
        return np.asarray(b.q[name].value, dtype=float)

    n, ds, cfg = b.n, b.ds, b.cfg
    dtds = val("dtds") * LETHARGY
    v = 1.0 / dtds
    gamma = np.broadcast_to(val("gamma"), (n,)).astype(float)
    f_i = val("F_i") * FORCE
    e_b = cfg.battery.energy_budget_J - np.concatenate([[0.0], np.cumsum(f_i[:-1] * ds)])
    r = cfg.vehicle.final_drive_ratio / cfg.vehicle.wheel_radius_m
    profile = Profile(
        s_m=b.track.s_m.copy(), dtds_spm=dtds, v_mps=v, v_max_mps=np.asarray(v_max_mps),
        E_kin_J=val("E_kin") * ENERGY, F_m_N=val("F_m") * FORCE, gamma=gamma,
        omega_m_radps=gamma * r * v, F_dc_N=val("F_dc") * FORCE, F_b_N=val("F_b") * FORCE,
        F_i_N=f_i, E_b_J=e_b)
    lap_time = float(np.sum(dtds) * ds)      # (1); the objective also holds the energy price
    return (lap_time, float(val("design_ratio")), float(np.sum(f_i) * ds), profile)


def solve_problem2(track: Track, cfg: Config) -> OCPSolution:
    """Problem 2 (speed-independent, no thermal network) for the configured transmission."""
    return solve_blocks(track, cfg, PROBLEM2[cfg.transmission.type])
