"""What a megajoule and a kelvin are worth (``summary.json`` ``sensitivities``), from the
duals: each checked against a finite difference of two solves.

Problem 2's duals are exact. Problem 1's bound multipliers (IPOPT, the speed free) are the
derivatives of Algorithm 1's lap time too (its fixed point is Problem 1's optimum to 1e-4 s).
Problem 3's duals hold vbar and so the time each cell takes: they are the right sign and
order but not the fixed point's derivative (measured 17-19 % high on the short track)."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import override
from lap_planner.core.ocp import solve_problem2
from lap_planner.core.params import NODE_NAMES
from lap_planner.core.scp import refine_with_nlp, solve_lap

SCARCE_J = 8e6             # the short track's lap takes 11 MJ unconstrained


def test_problem2_prices_the_energy_budget_as_its_finite_difference(cfg, short_track):
    scarce = override(cfg, battery__energy_budget_J=SCARCE_J)
    sens = solve_problem2(short_track, scarce).sensitivities
    step = 0.1e6
    up, down = (solve_problem2(short_track, override(cfg, battery__energy_budget_J=SCARCE_J + d))
                .lap_time_s for d in (step, -step))
    assert sens.energy_s_per_MJ == pytest.approx((up - down) / (2 * step / 1e6), rel=0.01)
    assert sens.energy_s_per_MJ < -0.1 and np.all(sens.limit_s_per_K == 0.0)
    # where energy is abundant it is worth nothing
    assert abs(solve_problem2(short_track, cfg).sensitivities.energy_s_per_MJ) < 1e-6


@pytest.mark.slow
def test_problem1_multipliers_are_the_lap_times_finite_differences(cfg, short_track):
    scarce = override(cfg, battery__energy_budget_J=SCARCE_J)
    lap = solve_lap(short_track, scarce, "long-run")
    refined = refine_with_nlp(short_track, scarce, lap)
    assert refined.lap is not None
    exact, held = refined.lap.solution.sensitivities, lap.solution.sensitivities

    def lap_time(**change):
        return solve_lap(short_track, override(scarce, **change), "long-run").solution.lap_time_s

    step = 0.2e6
    energy = (lap_time(battery__energy_budget_J=SCARCE_J + step)
              - lap_time(battery__energy_budget_J=SCARCE_J - step)) / (2 * step / 1e6)
    assert exact.energy_s_per_MJ == pytest.approx(energy, rel=0.03)
    # the magnets bind (long run, scarce energy); a kelvin more of their limit is worth
    binding = int(np.argmin(exact.limit_s_per_K))
    assert NODE_NAMES[binding] == "pm"
    limit = cfg.thermal.limit_degC.pm
    kelvin = (lap_time(thermal__limit_degC__pm=limit + 0.5)
              - lap_time(thermal__limit_degC__pm=limit - 0.5)) / 1.0
    assert exact.limit_s_per_K[binding] == pytest.approx(kelvin, rel=0.03)
    others = np.delete(exact.limit_s_per_K, binding)
    assert np.all(others <= 0.0) and np.all(np.abs(others) < 1e-4)
    # Problem 3's duals: the same sign and order, and off the fixed point's derivative by
    # what holding the speed (each cell's time) leaves out
    assert 0.5 * energy > held.energy_s_per_MJ > 1.5 * energy
    assert 0.5 * kelvin > held.limit_s_per_K[binding] > 1.5 * kelvin
