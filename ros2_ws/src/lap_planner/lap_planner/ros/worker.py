"""The planner node's solver process: one ``core.receding.Replanner`` in a worker of a
``concurrent.futures`` pool (spawn), so that CVXPY and Clarabel never hold the node's
interpreter lock and setpoints never wait for a solve.

The worker ignores SIGINT (the node shuts it down), runs at a lower priority than the nodes
(setpoints before solves; a stint worker lower still, replans before stint plans) and ends
within 0.25 s of its node's death, even by SIGKILL.
"""

from __future__ import annotations

import os

from lap_planner.core.errors import SolveError
from lap_planner.core.params import Config
from lap_planner.core.receding import Replanner
from lap_planner.core.signals import Plan, StintTargets, VehicleState
from lap_planner.processes import start_worker

_REPLANNER: Replanner | None = None


REPLAN_NICENESS = 10          # below the nodes: setpoints before solves
# the stint plans at the lines beside the replans: at 19, below them, the one from lap 2 of
# a 10-lap race took 34 s of wall time and lap 3 had none; at 10 every lap had its own, the
# race's time and the replans' p95 the same (741.8 s, 0.35 s against 741.7 s, 0.33 s). (At
# 10 the first stint plan, made on lap 1 then, had cost lap 1 1.4 s: it is made before the
# start now.)
STINT_NICENESS = REPLAN_NICENESS


def init(cfg: Config, niceness: int = REPLAN_NICENESS) -> None:
    """The pool's initializer, in the worker."""
    global _REPLANNER
    start_worker(os.getppid())
    os.nice(niceness)
    _REPLANNER = Replanner(cfg)


def reference() -> Plan:
    return _REPLANNER.reference()


def replan(state: VehicleState, previous: Plan, reference_plan: Plan,
           injected: str | None = None, stint: StintTargets | None = None) -> Plan | None:
    """A replan from ``state`` (to the ``stint`` plan's targets, if any; None past the flag,
    ``Replanner.replan``); ``injected``
    names a fault of the node's fault schedule that makes this solve fail (tests of the
    supervision)."""
    if injected:
        raise SolveError(f"injected solver failure ({injected})")
    _REPLANNER.fix_ratio(float(reference_plan.design_ratio))
    return _REPLANNER.replan(state, previous, reference_plan, stint)


def stint(state: VehicleState, laps: int, reference_plan: Plan) -> StintTargets:
    """The stint plan of the ``laps`` laps left from ``state`` (the reference's ratio)."""
    _REPLANNER.fix_ratio(float(reference_plan.design_ratio))
    return _REPLANNER.stint(state, laps)
