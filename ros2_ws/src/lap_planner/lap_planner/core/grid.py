"""The grid a lap is solved on: uniform at ds, or adaptive (fewer nodes where nothing happens).

An adaptive grid keeps a subset of the nodes of the uniform grid at ds (``Track.on_grid``), so
that corners and braking points are resolved exactly as on the uniform grid, and merges a run
of nodes into one cell while

- the cell is at most ``MAX_CELL_M`` long,
- the motor force varies over it by at most ``FORCE_TOL`` of the lap's largest |F_m|, and
- merging loses at most ``LAP_TOL`` of the lap time per metre of cell: the lap time (1)
  charges a cell the lethargy of its first node, so a run costs sum_k ds_k (max dt/ds -
  dt/ds_k) over it.

Refine and re-solve: the first grid comes from Problem 2 on the uniform grid; after Algorithm
1 on it, the rule is checked again on its solution read onto the uniform grid and the nodes it
asks for are put back, until none is (at most ``ROUNDS`` rounds). Measured (README, "An
adaptive grid"): it keeps the uniform lap to about 1e-5 and the temperatures of a 1 m
integration to 0.1 degC, but on the tracks we have it keeps 85-100 % of the nodes, so it costs
two to four times the uniform solve: the speed changes almost everywhere on a lap, and (1)
and (4) are first order in the cell.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from lap_planner.core.params import Config
from lap_planner.core.track import Track

if TYPE_CHECKING:                 # the solvers load when a grid solves (the CLI's options
    from lap_planner.core.scp import LapResult     # name the grids without loading them)

MAX_CELL_M = 200.0     # the longest cell [m]
FORCE_TOL = 0.1        # the largest change of F_m over a cell, of the lap's largest |F_m|
LAP_TOL = 2e-5         # lap time a merge may lose per metre of cell, of the lap time
ROUNDS = 4             # refine-and-resolve rounds at most


@dataclass(frozen=True)
class Gridded:
    """A lap solved on a grid: the grid (a ``Track``), the result (its history the last
    round's, its wall time the whole solve's) and the nodes each round solved on (one entry
    for a uniform grid)."""

    track: Track
    result: LapResult
    nodes_per_round: tuple[int, ...]


class UniformGrid:
    """Every node of the track at its ds (the thesis' grid)."""

    name = "uniform"

    def solve(self, track: Track, cfg: Config, thermal,
              progress: Callable[[str], None] | None = None) -> Gridded:
        from lap_planner.core.scp import solve_lap
        result = solve_lap(track, cfg, thermal, progress=progress)
        return Gridded(track=track, result=result, nodes_per_round=(track.n_points,))


class AdaptiveGrid:
    """A subset of the uniform nodes, refined from the solution (module docstring)."""

    name = "adaptive"

    def solve(self, track: Track, cfg: Config, thermal,
              progress: Callable[[str], None] | None = None) -> Gridded:
        from lap_planner.core.ocp import solve_problem2
        from lap_planner.core.scp import solve_lap
        say = progress or (lambda msg: None)
        t0 = time.perf_counter()
        if not track.uniform or track.geometry is None:
            raise ValueError("an adaptive grid starts from a uniform track with its geometry")
        first = solve_problem2(track, cfg)
        keep = kept_nodes(track, first.profile.F_m_N, first.profile.dtds_spm,
                          first.lap_time_s)
        rounds = []
        for k in range(1, ROUNDS + 1):
            grid = track.on_grid(track.s_m[keep])
            say(f"adaptive grid, round {k}: {grid.n_points} of {track.n_points} nodes "
                f"({grid.spacing_text()})")
            result = solve_lap(grid, cfg, thermal, progress=progress)
            rounds.append(grid.n_points)
            p = result.solution.profile
            more = np.union1d(keep, kept_nodes(track, grid.at(p.F_m_N, track.s_m),
                                               grid.at(p.dtds_spm, track.s_m),
                                               result.solution.lap_time_s))
            if more.size == keep.size:
                break
            keep = more
        # the result's wall time is the whole refinement's (Problem 2 and every round)
        return Gridded(track=grid, nodes_per_round=tuple(rounds),
                       result=dataclasses.replace(result,
                                                  wall_time_s=time.perf_counter() - t0))


GRIDS = {g.name: g for g in (UniformGrid(), AdaptiveGrid())}


def kept_nodes(track: Track, force_N: np.ndarray, dtds_spm: np.ndarray,
               lap_time_s: float) -> np.ndarray:
    """The nodes of the uniform ``track`` an adaptive grid keeps for a solution with motor
    force ``force_N`` and lethargy ``dtds_spm`` (N,) on it (the rules of the module
    docstring), as sorted indices starting with 0."""
    n, cell, s = track.n_points, track.cell_m, track.s_m
    f_tol = FORCE_TOL * float(np.max(np.abs(force_N)))
    per_m = LAP_TOL * lap_time_s / track.length_m
    f = np.append(force_N, force_N[0])
    keep, i = [0], 0
    while i < n:
        j = i + 1
        while j < n:
            length = s[j] - s[i] + cell[j]
            run = slice(i, j + 1)
            lost = float(np.sum(cell[run] * (dtds_spm[run].max() - dtds_spm[run])))
            if length > MAX_CELL_M or np.ptp(f[i:j + 2]) > f_tol or lost > per_m * length:
                break
            j += 1
        if j < n:
            keep.append(j)
        i = j
    return np.asarray(keep)
