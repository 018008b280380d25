"""The thesis' optimality checks of Algorithm 1 (section III-F); ``report.markdown`` writes
them up.

- lap time per Algorithm 1 iteration (thesis Fig. 13);
- contraction: max |v_k - v_final| and max |v_k - v_NLP| per iteration (Figs. 14, 15);
- the residual of the nonlinear thermal constraint (17) of the limiting node, evaluated at
  Algorithm 1's solution with its own speed, against the NLP's (Fig. 16);
- whether IPOPT moves when started exactly at Algorithm 1's solution;
- the NLP started with every scaled variable at one (the thesis: it does not converge).

The study runs the thesis' plain iteration (``algorithm.anderson_memory = 0``) so that the
contraction seen is that of the map vbar -> v itself.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from lap_planner.core.models import thermal as tn
from lap_planner.core.models.scenario import ThermalScenario, scenario
from lap_planner.core.nlp import NLPResult, Problem1
from lap_planner.core.ocp import Profile
from lap_planner.core.params import Config, with_overrides
from lap_planner.core.scp import LapResult, solve_lap
from lap_planner.core.track import Track


def network_residual_J(p: Profile, cfg: Config) -> np.ndarray:
    """(17) with the profile's own speed and the cell heat of ``models.thermal`` [J], shape
    (6, N); zero for a solution of Problem 1."""
    h, h_next = tn.step_times(p.cell_m, p.dtds_spm, np.roll(p.dtds_spm, -1))
    theta = p.theta_degC
    heat = tn.cell_heat_J(theta[:, :-1], p.node_losses_W, np.roll(p.node_losses_W, -1, axis=1),
                          h, h_next, p.averaged, p.midpoint_losses_W)
    return tn.network_residual(tn.network(cfg.thermal), theta[:, :-1], theta[:, 1:], heat, h,
                               h_next)


@dataclass(frozen=True)
class Study:
    """What the optimality study found (rendered by ``report.markdown.optimality``)."""

    track: Track
    cfg: Config
    initial: ThermalScenario
    alg: LapResult                  # Algorithm 1, plain iteration
    warm: NLPResult                 # IPOPT started at Algorithm 1's solution
    cold: NLPResult                 # IPOPT started with every scaled variable at one
    cold_time_s: float
    cold_limit_s: float
    start_violation: float          # of Problem 1 at Algorithm 1's solution
    limiting: str                   # the node whose residual of (17) is reported
    residual_alg_J: np.ndarray      # (17) with Algorithm 1's own speed, that node, (N,)
    residual_nlp_J: np.ndarray | None

    @property
    def v_nlp(self) -> np.ndarray | None:
        return self.warm.solution.profile.v_mps if self.warm.solution is not None else None


def study(track: Track, cfg: Config, initial: ThermalScenario | str = "long-run",
          progress=None, cold_limit_s: float = 300.0) -> Study:
    say = progress or (lambda msg: None)
    initial = scenario(initial)
    plain = with_overrides(cfg, {"algorithm.anderson_memory": 0,
                                 "algorithm.tolerance_mps": 1e-5,
                                 "algorithm.max_iterations": 15})
    alg = solve_lap(track, plain, initial, progress=say)
    v_max = track.v_max_mps(cfg.vehicle, cfg.mass_kg)
    problem = Problem1(track, cfg, initial, v_max, averaged=alg.solution.profile.averaged)
    warm = problem.start_from(alg.solution)
    res = problem.solve(warm)
    say(f"warm NLP: {res.return_status}, {res.iterations} iterations")
    t0 = time.perf_counter()
    cold = problem.solve(problem.ones(), warm=False, cpu_limit_s=cold_limit_s)
    cold_time = time.perf_counter() - t0
    say(f"cold NLP: {cold.return_status}, {cold.iterations} iterations")
    limiting = alg.limiting_node(cfg) or "pm"
    i_lim = tn.IDX[limiting]
    r_alg = network_residual_J(alg.solution.profile, cfg)[i_lim]
    r_nl = (network_residual_J(res.solution.profile, cfg)[i_lim]
            if res.solution is not None else None)
    return Study(track=track, cfg=cfg, initial=initial, alg=alg, warm=res, cold=cold,
                 cold_time_s=cold_time, cold_limit_s=cold_limit_s,
                 start_violation=problem.max_violation(warm), limiting=limiting,
                 residual_alg_J=r_alg, residual_nlp_J=r_nl)
