"""The options and helpers the ``lap-planner`` commands share (``cli``, ``bench``): the setup
and scenario options, the resolved configuration, the output folder, progress on stderr."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from lap_planner.core.errors import ConfigError
from lap_planner.core.params import MAX_POWER_PIECES, MAX_SPEED_KNOTS

PROG = "lap-planner"


def say(msg: str) -> None:
    print(f"{PROG}: {msg}", file=sys.stderr, flush=True)


# flag -> (dotted config path, conversion to SI)
OVERRIDES = {
    "track": ("track.name", lambda x: x),
    "transmission": ("transmission.type", lambda x: x),
    "energy_mj": ("battery.energy_budget_J", lambda x: x * 1e6),
    "ds_m": ("track.ds_m", lambda x: x),
}


def positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise argparse.ArgumentTypeError(f"{text!r}; allowed: a whole number >= 1")
    return value


def number_in(low: float, high: float, kind=int, unit: str = ""):
    """An argparse type: a number of ``kind`` (int or float) from ``low`` to ``high``."""
    what = "a whole number" if kind is int else "a number"

    def parse(text: str):
        try:
            value = kind(text)
        except ValueError:
            value = None
        if value is None or not low <= value <= high:
            raise argparse.ArgumentTypeError(f"{text!r}; allowed: {what} from {low:g} to "
                                             f"{high:g}{unit}")
        return value
    return parse


speed_knots = number_in(1, MAX_SPEED_KNOTS)
power_pieces = number_in(0, MAX_POWER_PIECES)
copper_coefficient = number_in(0.0, 0.02, float, " 1/K")


def add_setup_options(p: argparse.ArgumentParser, grid: bool = True) -> None:
    """--config, --track (and --ds-m): what every command that loads a car and a track takes."""
    p.add_argument("--config", metavar="FILE", help="YAML config (default: the packaged one)")
    p.add_argument("--track", metavar="NAME|FILE",
                   help="authored track name (le_mans, short) or a track file "
                        "(authored .yaml or racetrack-database .csv)")
    if grid:
        p.add_argument("--ds-m", type=float, metavar="X", help="grid step [m]")


def thermal_scenario(text: str):
    from lap_planner.core.models.scenario import scenario
    try:
        return scenario(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def add_scenario_options(p: argparse.ArgumentParser, thermal: str = "off",
                         energy: bool = True) -> None:
    """The setup options plus the scenario: transmission, thermal scenario, energy budget
    (``energy``: the command takes one budget)."""
    from lap_planner.core.models.scenario import SCENARIOS
    from lap_planner.core.models.transmission import TRANSMISSIONS
    add_setup_options(p)
    p.add_argument("--transmission", choices=tuple(TRANSMISSIONS))
    p.add_argument("--thermal", type=thermal_scenario, default=SCENARIOS[thermal],
                   metavar="|".join(SCENARIOS))
    if energy:
        p.add_argument("--energy-mj", type=float, metavar="X",
                       help="energy budget per lap [MJ]")


def add_nlp_option(p: argparse.ArgumentParser) -> None:
    p.add_argument("--nlp", action="store_true",
                   help="refine with the full NLP (Problem 1, CasADi/IPOPT)")


def add_grid_option(p: argparse.ArgumentParser) -> None:
    from lap_planner.core.grid import GRIDS
    p.add_argument("--grid", choices=tuple(GRIDS), default="uniform",
                   help="uniform at --ds-m, or adaptive: a subset of those nodes refined from "
                        "the solution (README, \"An adaptive grid\"; --ds-m is its finest "
                        "spacing)")


def resolve_config(args):
    from lap_planner.core.params import load_config, with_overrides
    cfg = load_config(args.config)
    for attr, (dotted, conv) in OVERRIDES.items():
        value = getattr(args, attr, None)
        if value is not None:
            cfg = with_overrides(cfg, {dotted: conv(value)},
                                 source="--" + attr.replace("_", "-"))
    return cfg


def check_available(args) -> None:
    if args.nlp and not args.thermal.constrained:
        raise ConfigError("--nlp: Problem 1 includes the thermal network; allowed with "
                          "--thermal cold-start or long-run")


def setup(args):
    """The resolved config, the output folder and the track of a command."""
    from lap_planner.core.track import load_track
    cfg = resolve_config(args)
    out = out_dir(args.out)
    track = load_track(cfg.track.name, cfg.track.ds_m, cfg.track.curvature_smoothing_m)
    return cfg, out, track


def out_dir(path: str) -> Path:
    out = Path(path)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(f"--out {path}: cannot create the output folder ({exc.strerror})"
                          ) from None
    return out
