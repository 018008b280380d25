"""The thermal scenarios of the thesis (III-C), as types: the initial condition (19) and what
it means in each place that needs it.

- ``Off``: no thermal constraints (Problem 2 only); the network is re-simulated along the
  solution from a cold start, which shows the overheating.
- ``ColdStart``: theta(0) = theta_inf (the coolant temperature).
- ``LongRun``: theta(0) = theta(S), the periodic lap of a long run.
- ``FromState``: theta(0) a given state, and theta(S) below a given one if asked (a lap of a
  stint: from the state the lap before left, to one the laps after can run from).

A scenario carries whether the thermal network constrains the lap, its rows in the SOCP
(``initial_rows``), its rows and bounds in Problem 1, and the start of the re-simulation.
"""

from __future__ import annotations

import numpy as np

from lap_planner.core.models import thermal as tn
from lap_planner.core.models.scale import THETA
from lap_planner.core.params import ThermalParams


class ThermalScenario:
    name = ""
    constrained = True          # whether the network (17)-(19) is part of the problem

    def __str__(self) -> str:
        return self.name

    def initial_rows(self, theta, theta0_scaled: float) -> list:
        """(19) on the network's temperatures ``theta`` (6, N+1), as constraints (CVXPY) or
        == 0 rows; ``theta0_scaled`` is the coolant temperature in the same units."""
        raise ValueError(f"thermal scenario {self.name!r} has no thermal network; allowed: "
                         "cold-start or long-run")

    def nlp_rows(self, theta, n: int, eq) -> None:
        """(19) as equality rows of Problem 1 (none where it is a bound)."""

    def nlp_start_bounds(self, coolant_scaled: float):
        """(19) as bounds of theta(0) in Problem 1, or None."""
        return None

    def start_temperature_degC(self, th: ThermalParams, cell_m, v_mps, omega_radps,
                               p_m_W) -> np.ndarray:
        """theta(0) [degC], (6,), to re-simulate the network along a lap from."""
        return np.full(6, th.coolant_temperature_degC)


class Off(ThermalScenario):
    name = "off"
    constrained = False


class ColdStart(ThermalScenario):
    name = "cold-start"

    def initial_rows(self, theta, theta0_scaled):
        return [theta[:, 0] == theta0_scaled]

    def nlp_start_bounds(self, coolant_scaled):
        return coolant_scaled


class LongRun(ThermalScenario):
    name = "long-run"

    def initial_rows(self, theta, theta0_scaled):
        return [theta[:, 0] == theta[:, theta.shape[1] - 1]]

    def nlp_rows(self, theta, n, eq):
        eq(theta[:, 0] - theta[:, n], 6)

    def start_temperature_degC(self, th, cell_m, v_mps, omega_radps, p_m_W):
        return tn.periodic_initial_state(th, cell_m, v_mps, omega_radps, p_m_W)


class FromState(ThermalScenario):
    """theta(0) = ``start_degC`` (6,); theta(S) <= ``end_max_degC`` (6,) if given."""

    name = "from-state"

    def __init__(self, start_degC, end_max_degC=None):
        self.start_degC = np.asarray(start_degC, dtype=float).reshape(6)
        self.end_max_degC = (None if end_max_degC is None
                             else np.asarray(end_max_degC, dtype=float).reshape(6))

    def initial_rows(self, theta, theta0_scaled):
        rows = [theta[:, 0] == self.start_degC / THETA]
        if self.end_max_degC is not None:
            rows.append(theta[:, theta.shape[1] - 1] <= self.end_max_degC / THETA)
        return rows

    def nlp_rows(self, theta, n, eq):
        if self.end_max_degC is not None:
            raise ValueError("Problem 1 takes no bound on the temperatures at the end of the "
                             "lap; allowed: a start state only")

    def nlp_start_bounds(self, coolant_scaled):
        return self.start_degC / THETA

    def start_temperature_degC(self, th, cell_m, v_mps, omega_radps, p_m_W):
        return self.start_degC.copy()


SCENARIOS = {s.name: s for s in (Off(), ColdStart(), LongRun())}


def scenario(value: str | ThermalScenario) -> ThermalScenario:
    """A scenario from its name (``off``, ``cold-start``, ``long-run``) or itself."""
    if isinstance(value, ThermalScenario):
        return value
    try:
        return SCENARIOS[value]
    except (KeyError, TypeError):
        raise ValueError(f"thermal scenario {value!r}; allowed: "
                         + ", ".join(SCENARIOS)) from None
