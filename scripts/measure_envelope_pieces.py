"""What-if measurement for the next step of the thermal-safety issue: the motor envelope
(12)-(13) with extra inner power pieces. The planner's identified limits are a torque plateau
and one power line, which exceed the plant's envelope at the knee; here K-1 chords of the
plant's power envelope between the knee and the top speed (under it where it is concave) are
added as rows of (13) by patching ``models.motor`` for this process only, and the plans of the
default model and of a loss table are driven on the plant (FGT, Le Mans, dt 10 ms).

    .venv/bin/python scripts/measure_envelope_pieces.py [K] [identification.json]

Until (13) takes several pieces in the model itself, this script is how the README's numbers
for it were measured.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from lap_planner.core import identify as idf
from lap_planner.core.models import motor as mt
from lap_planner.core.models.scale import FORCE, LETHARGY
from lap_planner.core.params import load_config
from lap_planner.core.plant import Motor
from lap_planner.core.scp import solve_lap
from lap_planner.core.track import load_track

sys.path.insert(0, str(Path(__file__).parent))
from measure_loss_table import table_config


def chords(cfg, knots: int) -> list[tuple[float, float]]:
    """(c1 [N*m], c2 [W]) of chords of the plant's power envelope P = c1 omega + c2 between
    ``knots`` speeds from the end of the torque plateau to the top speed."""
    motor = Motor(cfg.plant.motor, cfg.motor.max_speed_radps)
    w = np.linspace(10.0, cfg.motor.max_speed_radps, 800)
    env = motor.max_torque_Nm(w)
    knee = w[np.argmax(env < env[0] * (1 - 1e-6))]
    at = np.linspace(knee, cfg.motor.max_speed_radps, knots)
    p = np.interp(at, w, env * w)
    slope = np.diff(p) / np.diff(at)
    out = list(zip(slope, p[:-1] - slope * at[:-1]))
    lim = np.minimum(env[0], np.min([(c1 * w + c2) / w for c1, c2 in out], axis=0))
    print(f"{len(out)} pieces: above the plant's envelope by at most {(lim - env).max():.2f} "
          f"N*m, below it by at most {(env - lim).max():.2f} N*m", flush=True)
    return out


def patch(cfg, pieces) -> None:
    """Adds the pieces to (13) in every problem and in the force envelope."""
    ratio, count = float(mt.wheel_ratio(cfg)), cfg.motor.count
    rows, largest = mt.limit_rows, mt.max_motor_force_N

    def limit_rows(lim, f_m, gamma, dtds):
        out = rows(lim, f_m, gamma, dtds)
        for c1, c2 in pieces:
            power = count * c1 * ratio / FORCE * gamma + count * c2 * LETHARGY / FORCE * dtds
            out += [power - f_m, power + f_m]
        return out

    def max_motor_force_N(c, gamma, v_mps):
        out = largest(c, gamma, v_mps)
        v = np.maximum(np.asarray(v_mps, dtype=float), 1e-9)
        for c1, c2 in pieces:
            out = np.minimum(out, count * (c1 * ratio * np.asarray(gamma) + c2 / v))
        return out

    mt.limit_rows, mt.max_motor_force_N = limit_rows, max_motor_force_N


def main() -> None:
    knots = int(sys.argv[1]) if len(sys.argv) > 1 else 6
    path = sys.argv[2] if len(sys.argv) > 2 else "docs/identification_table/identification.json"
    with open(path) as f:
        report = json.load(f)
    cfg = load_config()
    patch(cfg, chords(cfg, knots))
    track = load_track("le_mans", 10.0)
    for name, c in (("one Q_i + pieces", cfg), ("table + pieces", table_config(cfg, report))):
        for scenario in ("cold-start", "long-run"):
            lap = solve_lap(track, c, scenario)
            data, _ = idf.validate(track, c, lap, 0.01)
            drift = ", ".join(f"{n} {v:.2f}" for n, v in data["temperature_drift_degC"].items())
            print(f"{name}, {scenario}: drift {drift} degC; battery "
                  f"{data['battery_drift_pct']:.2f} %; lap {data['lap_time_plan_s']:.2f} / "
                  f"{data['lap_time_plant_s']:.2f} s; {len(lap.history) - 1} solves; "
                  f"{data['envelope_clipped_steps']} clipped steps", flush=True)


if __name__ == "__main__":
    main()
