"""What a megajoule and a kelvin are worth (``summary.json`` ``sensitivities``), from the
duals: each checked against a finite difference of two solves.

Problem 2's duals are exact. Problem 1's bound multipliers (IPOPT, the speed free) are the
derivatives of Algorithm 1's lap time too (its fixed point is Problem 1's optimum to 1e-4 s).
Problem 3's duals hold vbar and so the time each cell takes: they are the right sign and
order but not the fixed point's derivative (measured 17-19 % high on the short track)."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import more_power, override
from lap_planner.core.models import vehicle as vh
from lap_planner.core.ocp import problem2_blocks, solve_blocks, solve_problem2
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


def test_problem2_prices_power_and_vmax_per_metre_as_their_finite_differences(cfg,
                                                                             short_track):
    """profile.csv's dtdP_s_per_kWm and dtdvmax_s_per_mpsm: summed over the metres a change
    covers, the lap time's change."""
    scarce = override(cfg, battery__energy_budget_J=SCARCE_J)
    sens, cell = solve_problem2(short_track, scarce).sensitivities, short_track.cell_m
    assert np.all(sens.power_s_per_kWm <= 0) and np.all(sens.vmax_s_per_mpsm <= 0)
    # 0.5 kW more or less per motor everywhere
    d = 500.0        # W per motor; 2 kW moves the knee of the torque line and the first
    #                  piece by 12 rad/s, enough to bend the difference by 1.6 %
    up, down = (solve_problem2(short_track, more_power(scarce, k))
                .lap_time_s for k in (d, -d))
    predicted = np.sum(sens.power_s_per_kWm * cell) * cfg.motor.count * d / 1e3
    assert predicted == pytest.approx((up - down) / 2, rel=0.01) and predicted < -0.02
    # v_max 0.2 m/s higher or lower over the slowest corner's 110 m only
    v_max = short_track.v_max_mps(cfg.vehicle, cfg.mass_kg)
    corner = np.arange(-5, 6) + int(np.argmin(v_max))
    bump = np.zeros_like(v_max)
    bump[corner] = 0.2
    up, down = (solve_blocks(short_track, scarce, problem2_blocks(), v_max_mps=v_max + k)
                .lap_time_s for k in (bump, -bump))
    predicted = np.sum((sens.vmax_s_per_mpsm * cell)[corner]) * 0.2
    assert predicted == pytest.approx((up - down) / 2, rel=0.01) and predicted < -0.01


@pytest.mark.slow
def test_problem1_multipliers_are_the_lap_times_finite_differences(cfg, short_track):
    scarce = override(cfg, battery__energy_budget_J=SCARCE_J)
    lap = solve_lap(short_track, scarce, "long-run")
    refined = refine_with_nlp(short_track, scarce, lap)
    assert refined.lap is not None
    exact, held = refined.lap.solution.sensitivities, lap.solution.sensitivities
    cell = short_track.cell_m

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
    # the power limit, 0.5 kW per motor more or less everywhere
    d = 500.0        # W per motor; 2 kW moves the knee of the torque line and the first
    #                  piece by 12 rad/s, enough to bend the difference by 1.6 %
    power = (solve_lap(short_track, more_power(scarce, d), "long-run").solution.lap_time_s
             - solve_lap(short_track, more_power(scarce, -d), "long-run").solution.lap_time_s) / 2
    predicted = np.sum(exact.power_s_per_kWm * cell) * cfg.motor.count * d / 1e3
    assert predicted == pytest.approx(power, rel=0.05) and predicted < -0.005
    # v_max, 0.2 m/s more or less everywhere: Problem 1 again with its bound (7) moved
    from lap_planner.core.nlp import Problem1
    v_max = short_track.v_max_mps(cfg.vehicle, cfg.mass_kg)
    problem = Problem1(short_track, scarce, "long-run", v_max,
                       averaged=lap.solution.profile.averaged)
    x = problem.solve(problem.start_from(lap.solution)).x
    # one problem serves other bounds, never another car
    with pytest.raises(ValueError, match="vehicle.mass_kg"):
        problem.set_bounds(override(scarce, vehicle__mass_kg=1400.0))
    laps = []
    for k in (0.2, -0.2):
        problem.layout.put(problem.ubx, "E_kin", vh.kinetic_cap(cfg.mass_kg, v_max + k))
        laps.append(problem.solve(x).lap_time_s)
    predicted = np.sum(exact.vmax_s_per_mpsm * cell) * 0.2
    assert predicted == pytest.approx((laps[0] - laps[1]) / 2, rel=0.05) and predicted < -0.05
    # Problem 3's duals: the same sign and order, and off the fixed point's derivative by
    # what holding the speed (each cell's time) leaves out
    assert 0.5 * energy > held.energy_s_per_MJ > 1.5 * energy
    assert 0.5 * kelvin > held.limit_s_per_K[binding] > 1.5 * kelvin
