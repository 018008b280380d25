"""Shared fixtures: the packaged config, the authored tracks, a CLI runner."""

from __future__ import annotations

import os

import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from lap_planner.cli import main
from lap_planner.core.params import NODE_NAMES, load_config, with_overrides
from lap_planner.core.track import load_track

REPO = Path(__file__).resolve().parents[1]
SHARED_TRACKS = REPO.parent / "shared" / "tracks"


@pytest.fixture(scope="session")
def cfg():
    return load_config()


@pytest.fixture(scope="session")
def short_track():
    return load_track("short", 10.0)


@pytest.fixture(scope="session")
def le_mans():
    return load_track("le_mans", 10.0)


def override(cfg, **dotted):
    """with_overrides with keyword syntax: override(cfg, battery__energy_budget_J=3e7)."""
    return with_overrides(cfg, {k.replace("__", "."): v for k, v in dotted.items()})


def more_power(cfg, watts: float):
    """``cfg`` with every piece of (13) raised by ``watts`` per motor (c_m2 of the thesis'
    line and of each further piece): what ``dtdP_s_per_kWm`` prices."""
    m = cfg.motor
    return override(cfg, motor__power_limit_c2_W=m.power_limit_c2_W + watts,
                    motor__power_pieces_c2_W=tuple(c + watts for c in m.power_pieces_c2_W))


def speed_table(cfg, grid=(300.0, 600.0, 900.0)):
    """``cfg`` with a loss table over the motor speed: at knot j the default Q_i scaled by
    1 + 0.2 j and with 10 W j added to its constant, PSD at every knot."""
    import numpy as np
    losses = cfg.thermal.losses
    tables = {}
    for n in NODE_NAMES:
        q = losses.matrices(n)[0]
        lift = np.zeros_like(q)
        lift[0, 0] = 10.0
        tables[f"thermal.losses.{n}"] = [float(x) for j in range(len(grid))
                                         for x in ((1 + 0.2 * j) * q + j * lift).ravel()]
    return with_overrides(cfg, {"thermal.losses.speed_grid_radps": list(grid), **tables})


def power_shaped(cfg, h_W=40.0, quartic_W=60.0):
    """``cfg`` with (16)'s power terms on every node: at knot j of its table (h, p^4)
    coefficients (1 + 0.5 j) times ``h_W`` and ``quartic_W``."""
    knots = len(cfg.thermal.losses.speed_grid_radps)
    terms = [c * (1 + 0.5 * j) for j in range(knots) for c in (h_W, quartic_W)]
    return with_overrides(cfg, {f"thermal.losses.power_terms_W.{n}": terms for n in NODE_NAMES})


def copper_factor(cfg, beta=0.00393):
    """``cfg`` with the windings' losses (wd, ew) times 1 + beta (theta - 20 degC)."""
    return with_overrides(cfg, {f"thermal.losses.temperature_coeff_perK.{n}": beta
                                for n in ("wd", "ew")})


def first_knot(cfg):
    """``cfg`` with one Q_i per node: each node's matrix at the first knot of its table."""
    losses = cfg.thermal.losses
    return with_overrides(cfg, {"thermal.losses.speed_grid_radps": [0.0], **{
        f"thermal.losses.{n}": [float(x) for x in losses.matrices(n)[0].ravel()]
        for n in NODE_NAMES}})


def run_cli(args, capsys):
    """Run `lap-planner ARGS` in-process; returns (exit code, stdout, stderr)."""
    code = main([str(a) for a in args])
    out, err = capsys.readouterr()
    return code, out, err


def run_cli_process(args, timeout=300):
    """Run `python -m lap_planner ARGS` as a real process (exit code, stdout, stderr)."""
    proc = subprocess.run([sys.executable, "-m", "lap_planner", *map(str, args)],
                          capture_output=True, text=True, timeout=timeout)
    return proc.returncode, proc.stdout, proc.stderr


def default_yaml_data():
    from lap_planner.core.params import default_config_path
    return yaml.safe_load(default_config_path().read_text())


def write_yaml(path: Path, data) -> Path:
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def domain(offset: int) -> int:
    """A ROS_DOMAIN_ID of the tests (110-189): each pytest-xdist worker has a block of 40 of
    its own (gw0 110-149, gw1 150-189), so the ROS tests of two workers never share one; the
    test's ``offset`` (each test its own, below 40) and the process id pick one in it."""
    worker = os.environ.get("PYTEST_XDIST_WORKER", "gw0")
    block = int(worker[2:]) % 2 if worker[2:].isdigit() else 0
    return 110 + 40 * block + (os.getpid() + offset) % 40


# 127.0.0.1 and ::1 as /proc/net/tcp{,6} write them
LOOPBACK = {"0100007F", "00000000000000000000000001000000"}


def listening() -> set[tuple[str, int]]:
    """(address, port) of every listening TCP socket of this machine's network namespace."""
    found = set()
    for name in ("/proc/net/tcp", "/proc/net/tcp6"):
        for line in open(name).read().splitlines()[1:]:
            parts = line.split()
            if parts[3] == "0A":                              # LISTEN
                address, port = parts[1].split(":")
                found.add((address, int(port, 16)))
    return found

