"""The transmission variants of eq. (10), as types: everything that differs between a
fixed-gear transmission (FGT) and a continuously variable one (CVT) is stated here, once.

- FGT: one ratio gamma(s) = gamma_1 for the whole lap; gamma_1 is the design variable.
- CVT: gamma(s) in [gamma_max / c_gamma, gamma_max]; gamma_max is the design variable.

A type carries its design bounds and fixed ratio (from its params, which also hold the
efficiency and the added mass that ``Config.drivetrain_efficiency`` and ``Config.mass_kg``
read from the selected transmission), the block it adds to the SOCPs (``ocp_block``), its rows
and bounds in Problem 1, the config key that fixes the design ratio, and its name in
``summary.json``. CVXPY is imported
only by the SOCP blocks, so that the nodes' exchanged types (``core.signals``) need no
optimiser.
"""

from __future__ import annotations

import numpy as np

from lap_planner.core.models.motor import max_motor_speed_mps
from lap_planner.core.params import Config, CVTParams, FGTParams, with_overrides


class Transmission:
    """The common part: the design ratio (FGT gamma_1, CVT gamma_max)."""

    name = ""                 # "fgt" | "cvt", transmission.type
    symbol = ""               # the design ratio in text
    summary_key = ""          # its key in summary.json
    fixed_field = ""          # the params field that fixes the design ratio (null: free)
    bound_fields = ("", "")   # the params fields bounding a free design ratio
    params: FGTParams | CVTParams

    def __init__(self, params):
        self.params = params

    @property
    def fixed_ratio(self) -> float | None:
        """The design ratio given by the config (None: the optimiser chooses it)."""
        return getattr(self.params, self.fixed_field)

    @property
    def ratio_bounds(self) -> tuple[float, float]:
        """Where the optimiser may choose the design ratio."""
        return tuple(getattr(self.params, f) for f in self.bound_fields)

    @property
    def ratio_key(self) -> str:
        """The config key that fixes the design ratio."""
        return f"transmission.{self.name}.{self.fixed_field}"

    def fixing_ratio(self, cfg: Config, ratio: float) -> Config:
        """``cfg`` with the design ratio fixed at ``ratio`` (the planner's replans)."""
        if getattr(cfg.transmission.selected, self.fixed_field) == ratio:
            return cfg
        return with_overrides(cfg, {self.ratio_key: float(ratio)})

    def default_ratio(self, cfg: Config) -> float:
        """The ratio to hold before a plan exists: the fixed one if configured, else the one
        that reaches the top speed at the motor's speed limit (within the allowed range)."""
        if self.fixed_ratio is not None:
            return self.fixed_ratio
        lo, hi = self.ratio_bounds
        top = max_motor_speed_mps(cfg, 1.0) / cfg.vehicle.top_speed_mps     # (14) at gamma
        return float(min(max(top, lo), hi))

    def ratio_span(self) -> tuple[float, float]:
        """The smallest and largest ratio gamma(s) any node can take."""
        raise NotImplementedError

    def design_bounds(self) -> tuple[float, float]:
        """Bounds of the design ratio as a variable (equal when it is fixed)."""
        if self.fixed_ratio is not None:
            return self.fixed_ratio, self.fixed_ratio
        return self.ratio_bounds

    # -- SOCP (core.ocp) ---------------------------------------------------------------------
    def ocp_block(self, b) -> None:
        """Adds ``gamma`` (per node, or a constant) and ``design_ratio`` to ``b.q``."""
        raise NotImplementedError

    # -- Problem 1 (core.nlp): the ratio per node ``gamma`` and the scalar ``gamma_max`` -----
    def nlp_rows(self, gamma, gamma_max, n: int, geq, eq) -> None:
        raise NotImplementedError

    def nlp_bounds(self, put) -> None:
        """``put(name, lower, upper)`` for the design variable's bounds."""
        raise NotImplementedError

    def nlp_design(self, gamma: np.ndarray, gamma_max: float) -> float:
        raise NotImplementedError

    def nlp_gamma_max(self, design_ratio: float) -> float:
        """The start value of ``gamma_max`` for a solution of this design ratio."""
        raise NotImplementedError


class FGT(Transmission):
    """(10), fixed gear: gamma(s) = gamma_1."""

    name, symbol, summary_key = "fgt", "gamma_1", "gear_ratio"
    fixed_field, bound_fields = "gear_ratio", ("gear_ratio_min", "gear_ratio_max")

    def ocp_block(self, b) -> None:
        """A free gamma_1 is carried as one copy per node chained by gamma[i+1] = gamma[i]: the
        same problem, but without a dense column in the KKT matrix (one scalar in every limit
        and loss row), which made each Clarabel iteration of Problem 3 about 1.7x slower."""
        import cvxpy as cp
        if self.fixed_ratio is not None:
            g = cp.Constant(float(self.fixed_ratio))
            b.q.update(gamma=g, design_ratio=g)
            return
        lo, hi = self.ratio_bounds
        g = cp.Variable(b.n, name="gamma_1")
        b.constraints += [g[1:] == g[:-1], g[0] >= lo, g[0] <= hi]
        b.q.update(gamma=g, design_ratio=g[0])

    def ratio_span(self) -> tuple[float, float]:
        return self.design_bounds()

    def nlp_rows(self, gamma, gamma_max, n, geq, eq) -> None:
        eq(gamma[1:] - gamma[:-1], n - 1)

    def nlp_bounds(self, put) -> None:
        put("gamma", *self.design_bounds())
        put("gamma_max", 0.0, 0.0)                   # unused by the FGT

    def nlp_design(self, gamma, gamma_max) -> float:
        return float(gamma[0])

    def nlp_gamma_max(self, design_ratio) -> float:
        return 0.0


class CVT(Transmission):
    """(10), continuously variable: gamma(s) in [gamma_max / c_gamma, gamma_max]."""

    name, symbol, summary_key = "cvt", "gamma_max", "gear_ratio_max"
    fixed_field = "gear_ratio_max"
    bound_fields = ("gear_ratio_max_min", "gear_ratio_max_max")

    def ocp_block(self, b) -> None:
        import cvxpy as cp
        if self.fixed_ratio is not None:
            g_max = cp.Constant(float(self.fixed_ratio))
        else:
            lo, hi = self.ratio_bounds
            g_max = cp.Variable(name="gamma_max")
            b.constraints += [g_max >= lo, g_max <= hi]
        g = cp.Variable(b.n, name="gamma")
        b.constraints += [g <= g_max, g >= g_max / self.params.coverage]
        b.q.update(gamma=g, design_ratio=g_max)

    def ratio_span(self) -> tuple[float, float]:
        lo, hi = self.design_bounds()
        return lo / self.params.coverage, hi

    def nlp_rows(self, gamma, gamma_max, n, geq, eq) -> None:
        geq(gamma_max[0] - gamma, n)
        geq(gamma - gamma_max[0] / self.params.coverage, n)

    def nlp_bounds(self, put) -> None:
        put("gamma_max", *self.design_bounds())

    def nlp_design(self, gamma, gamma_max) -> float:
        return float(gamma_max)

    def nlp_gamma_max(self, design_ratio) -> float:
        return float(design_ratio)


TRANSMISSIONS = {"fgt": FGT, "cvt": CVT}


def transmission(cfg: Config) -> Transmission:
    """The configured transmission (``transmission.type``) as its type."""
    t = cfg.transmission
    return TRANSMISSIONS[t.type](t.selected)
