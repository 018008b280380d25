"""Typed, validated configuration: frozen dataclasses loaded from one YAML file.

The YAML file has the ROS 2 params-file layout (``/**: {ros__parameters: {...}}``) so the same
file configures the offline CLI and the ROS nodes; a plain mapping without that wrapper is
accepted too. Every field declares its unit and its allowed range next to its default; the
loader rejects unknown keys, missing keys, wrong types, NaN/inf and out-of-range values with one
line naming the file, the dotted field, the value and what is allowed.

Vehicle and powertrain quantities follow the thesis (section II): two identical motors, an FGT
or a CVT, a final drive, a quadratic battery loss model.
"""

from __future__ import annotations

import dataclasses
import math
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any
from collections.abc import Mapping

from lap_planner.core.errors import ConfigError
from lap_planner.core.inputs import MAX_CONFIG_BYTES, load_yaml_file, show

GRAVITY_MPS2 = 9.81
MAX_INT = 1e9             # no count or iteration limit of ours needs more


def spec(default: Any, unit: str = "", *, gt: float | None = None, ge: float | None = None,
         lt: float | None = None, le: float | None = None, choices: tuple | None = None,
         doc: str = "", empty: bool = False):
    """A dataclass field with its unit and allowed range (checked by the loader); a list
    field may be empty only with ``empty``."""
    return field(default=default, metadata={
        "unit": unit, "gt": gt, "ge": ge, "lt": lt, "le": le, "choices": choices, "doc": doc,
        "empty": empty})


def _allowed(meta: Mapping[str, Any]) -> str:
    parts = []
    if meta.get("choices"):
        return "one of " + ", ".join(repr(c) for c in meta["choices"])
    for key, sym in (("gt", ">"), ("ge", ">="), ("lt", "<"), ("le", "<=")):
        if meta.get(key) is not None:
            parts.append(f"{sym} {meta[key]:g}")
    unit = f" {meta['unit']}" if meta.get("unit") else ""
    return ("a number " + " and ".join(parts) + unit) if parts else f"a number{unit}"


# --------------------------------------------------------------------------------------------
# Parameter sections
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class VehicleParams:
    """Chassis, aerodynamics and tyres (eqs. (3)-(7)) and what shapes v_max(s)."""

    mass_kg: float = spec(1342.0, "kg", gt=0, doc="total mass with the FGT (thesis III)")
    drag_coefficient: float = spec(0.70, "", ge=0, doc="c_d in (5)")
    frontal_area_m2: float = spec(1.0, "m^2", gt=0, doc="A_f in (5)")
    air_density_kgpm3: float = spec(1.2, "kg/m^3", gt=0, doc="rho in (5)")
    rolling_resistance: float = spec(0.012, "", ge=0, lt=1, doc="c_r in (5)")
    wheel_radius_m: float = spec(0.34, "m", gt=0, doc="r_w in (9), (12)-(14)")
    final_drive_ratio: float = spec(1.0, "", gt=0, doc="gamma_fd in (9), (14)")
    downforce_area_m2: float = spec(2.5, "m^2", ge=0, doc="C_L*A for the cornering limit")
    tyre_friction: float = spec(1.6, "", gt=0, doc="lateral friction coefficient mu")
    max_deceleration_mps2: float = spec(25.0, "m/s^2", gt=0, doc="braking envelope")
    top_speed_mps: float = spec(95.0, "m/s", gt=0, doc="speed cap of v_max(s)")


@dataclass(frozen=True)
class FGTParams:
    """Fixed-gear transmission: ratio gamma_1 is the design variable (eq. (10))."""

    efficiency: float = spec(0.98, "", gt=0, le=1, doc="EM-to-wheel efficiency (thesis III)")
    gear_ratio: float | None = spec(None, "", gt=0, doc="gamma_1; null = optimise it")
    gear_ratio_min: float = spec(1.0, "", gt=0, doc="lower bound when optimising gamma_1")
    gear_ratio_max: float = spec(15.0, "", gt=0, doc="upper bound when optimising gamma_1")
    extra_mass_kg = 0.0          # not a field: the car's mass is the FGT car's


@dataclass(frozen=True)
class CVTParams:
    """Continuously variable transmission, gamma in [gamma_max/c_gamma, gamma_max] (eq. (10))."""

    efficiency: float = spec(0.96, "", gt=0, le=1, doc="EM-to-wheel efficiency (thesis III)")
    extra_mass_kg: float = spec(51.0, "kg", doc="added to vehicle.mass_kg (1393 kg car)")
    coverage: float = spec(4.0, "", gt=1, doc="c_gamma = gamma_max / gamma_min")
    gear_ratio_max: float | None = spec(None, "", gt=0, doc="gamma_max; null = optimise it")
    gear_ratio_max_min: float = spec(1.0, "", gt=0, doc="lower bound when optimising gamma_max")
    gear_ratio_max_max: float = spec(30.0, "", gt=0, doc="upper bound when optimising gamma_max")


@dataclass(frozen=True)
class TransmissionParams:
    type: str = spec("fgt", choices=("fgt", "cvt"), doc="which transmission the car has")
    fgt: FGTParams = field(default_factory=FGTParams)
    cvt: CVTParams = field(default_factory=CVTParams)

    @property
    def selected(self) -> FGTParams | CVTParams:
        """The parameters of the transmission the car has (``type``)."""
        return getattr(self, self.type)


def _same_pieces(section: str, name_a: str, a: tuple, name_b: str, b: tuple) -> None:
    """Two lists that describe the same pieces must be as long as each other."""
    if len(a) != len(b):
        raise ConfigError(f"{section}: {name_a} has {len(a)} pieces but {name_b} has "
                          f"{len(b)}; allowed: the same number")


MAX_POWER_PIECES = 16          # further pieces of the motor's power limit (13)
POWER_PIECES = 5               # ... as identified by default (``core.identify``)


@dataclass(frozen=True)
class MotorParams:
    """Limits (12)-(14) and the speed-independent loss model (15), per motor."""

    count: int = spec(2, "", ge=1, doc="identical, identically operated motors")
    max_torque_Nm: float = spec(299.788, "N*m", gt=0, doc="T_max in (12), per motor")
    power_limit_c1_Nm: float = spec(12.7857, "W/(rad/s)", ge=0,
                                    doc="c_m1 in (13): P_max = c_m1*omega_m + c_m2, per motor")
    power_limit_c2_W: float = spec(104736.0, "W", gt=0, doc="c_m2 in (13), per motor")
    max_speed_radps: float = spec(1047.0, "rad/s", gt=0, doc="omega_m,max in (14) (10000 rpm)")
    loss_alpha_perW: float = spec(4.86578e-07, "1/W", ge=0,
                                  doc="alpha_m in P_dc = P_m + alpha_m*P_m^2, per motor")
    power_pieces_c1_Nm: tuple[float, ...] = spec(
        (136.902, 37.4043, 15.8519, 7.08346, 3.20237), "W/(rad/s)", empty=True, doc=(
            "c_m1 of further pieces of (13), P_max = min over the pieces of c_m1*omega_m + "
            "c_m2, per motor (chords of the envelope past its knee); [] = (13) alone, the "
            "thesis"))
    power_pieces_c2_W: tuple[float, ...] = spec(
        (46868.6, 90590.7, 103332.0, 109817.0, 113314.0), "W", ge=0, empty=True,
        doc="c_m2 of those pieces, one per c_m1")

    def __post_init__(self) -> None:
        c1, c2 = self.power_pieces_c1_Nm, self.power_pieces_c2_W
        _same_pieces("motor", "power_pieces_c1_Nm", c1, "power_pieces_c2_W", c2)
        if len(c1) > MAX_POWER_PIECES:
            raise ConfigError(f"motor.power_pieces_c1_Nm has {len(c1)} pieces; allowed: at "
                              f"most {MAX_POWER_PIECES}")
        for k, (a, b) in enumerate(zip(c1, c2)):
            if not a * self.max_speed_radps + b > 0:
                raise ConfigError(
                    f"motor: power piece {k} (c_m1 {a:g} W/(rad/s), c_m2 {b:g} W) allows no "
                    f"power at max_speed_radps {self.max_speed_radps:g}; allowed: "
                    "c_m1*omega_m,max + c_m2 > 0")


@dataclass(frozen=True)
class BatterySoEParams:
    """SoE-dependent battery (eqs. (22)-(24)): P_oc(E_b) <= a_k E_b + c_k for every piece k."""

    poc_slope_WpJ: tuple[float, ...] = spec((0.356098, 0.0934704, 0.0619493), "W/J",
                                            doc="a_k, non-increasing (concave P_oc)")
    poc_intercept_W: tuple[float, ...] = spec((5510300.0, 6055780.0, 7086400.0), "W",
                                              doc="c_k = b_k E_b,max, non-decreasing")

    def __post_init__(self) -> None:
        a, c = self.poc_slope_WpJ, self.poc_intercept_W
        _same_pieces("battery.soe", "poc_slope_WpJ", a, "poc_intercept_W", c)
        if any(x < y for x, y in zip(a, a[1:])) or any(x > y for x, y in zip(c, c[1:])):
            raise ConfigError("battery.soe: slopes must not increase and intercepts must not "
                              "decrease from piece to piece (a concave P_oc, thesis (23))")
        if min(c) <= 0:
            raise ConfigError("battery.soe.poc_intercept_W: allowed: positive values")

@dataclass(frozen=True)
class BatteryParams:
    """Battery of eqs. (20), (21), (25), (26)."""

    energy_budget_J: float = spec(50e6, "J", gt=0, doc="E_b0, energy per lap (50 MJ abundant)")
    stint_budget_J: float = spec(0.0, "J", ge=0, le=1e10,
                                 doc="a race (lap-planner race) with one budget for all its "
                                     "laps, not refilled at the line (needs planner.stint_laps); "
                                     "0 = energy_budget_J each lap")
    aux_power_W: float = spec(1000.0, "W", ge=0, doc="P_aux in (20)")
    loss_alpha_perW: float = spec(1.16879e-07, "1/W", ge=0,
                                  doc="alpha_b in P_i = P_b + alpha_b*P_b^2, whole pack")
    soe: BatterySoEParams = field(default_factory=BatterySoEParams)



NODE_NAMES = ("sf", "rt", "pm", "st", "wd", "ew")


class PerNode:
    """One field per thermal node, in NODE_NAMES order."""

    def as_tuple(self) -> tuple:
        return tuple(getattr(self, n) for n in NODE_NAMES)


@dataclass(frozen=True)
class NodeValues(PerNode):
    """One value per thermal node: shaft, rotor, magnets, stator, windings, end-windings."""

    sf: float = spec(dataclasses.MISSING, gt=0)
    rt: float = spec(dataclasses.MISSING, gt=0)
    pm: float = spec(dataclasses.MISSING, gt=0)
    st: float = spec(dataclasses.MISSING, gt=0)
    wd: float = spec(dataclasses.MISSING, gt=0)
    ew: float = spec(dataclasses.MISSING, gt=0)


def _node_values(**kw) -> Any:
    return field(default_factory=lambda: NodeValues(**kw))


@dataclass(frozen=True)
class NodeMargins(PerNode):
    """One non-negative value per thermal node [degC] (a margin may be zero)."""

    sf: float = spec(dataclasses.MISSING, "degC", ge=0, le=50)
    rt: float = spec(dataclasses.MISSING, "degC", ge=0, le=50)
    pm: float = spec(dataclasses.MISSING, "degC", ge=0, le=50)
    st: float = spec(dataclasses.MISSING, "degC", ge=0, le=50)
    wd: float = spec(dataclasses.MISSING, "degC", ge=0, le=50)
    ew: float = spec(dataclasses.MISSING, "degC", ge=0, le=50)


# The windings' losses are copper's: identification gives their temperature factor copper's
# resistance coefficient at 20 degC, 0.00393 1/K (annealed copper, IEC 60028), as known
# rather than fitted.
COPPER_NODES = ("wd", "ew")
COPPER_COEFF_PERK = 0.00393


@dataclass(frozen=True)
class NodeTemperatureCoefficients(PerNode):
    """One temperature coefficient per thermal node [1/K] (zero: no dependence)."""

    sf: float = spec(0.0, "1/K", ge=0, le=0.02)
    rt: float = spec(0.0, "1/K", ge=0, le=0.02)
    pm: float = spec(0.0, "1/K", ge=0, le=0.02)
    st: float = spec(0.0, "1/K", ge=0, le=0.02)
    wd: float = spec(0.0, "1/K", ge=0, le=0.02)
    ew: float = spec(0.0, "1/K", ge=0, le=0.02)


@dataclass(frozen=True)
class Conductances:
    """Heat-transfer coefficients k_ij of the network of section II-D [W/K]."""

    sf_rt: float = spec(30.0, "W/K", gt=0)
    rt_pm: float = spec(40.0, "W/K", gt=0)
    rt_st: float = spec(6.5, "W/K", gt=0, doc="across the air gap")
    st_wd: float = spec(180.0, "W/K", gt=0, doc="slot liner")
    wd_ew: float = spec(10.0, "W/K", gt=0, doc="axial conduction along the copper")
    st_inf: float = spec(350.0, "W/K", gt=0, doc="water jacket to the coolant")


Matrix = tuple[float, ...]    # a symmetric n x n matrix, row-major (ROS parameters are flat)


POWER_TERMS = 2               # convex terms of the power in (16) beside x^T Q x, per knot


def _power_terms():
    return spec((0.0,) * POWER_TERMS, "W", ge=0)


@dataclass(frozen=True)
class NodePowerTerms(PerNode):
    """Per node, at each knot of the loss table, the coefficients [W] of (16)'s two convex
    terms of the motor power p = P_m / 100 kW beside the quadratic form: h(p) = sqrt(p^2 +
    0.05^2) - 0.05 (a smoothed |p|) and p^4; K pairs (h, p^4) one after the other, or one
    pair for every knot, each >= 0 (zeros: the thesis' form)."""

    sf: tuple[float, ...] = _power_terms()
    rt: tuple[float, ...] = _power_terms()
    pm: tuple[float, ...] = _power_terms()
    st: tuple[float, ...] = _power_terms()
    wd: tuple[float, ...] = _power_terms()
    ew: tuple[float, ...] = _power_terms()

# Loss features (eq. (16)), normalised: x_sf = [1, w], x_pm/rt/st = [1, w, p],
# x_wd/ew = [1, w, p, t] with w = omega_m / 1000 rad/s, p = P_m / 100 kW (per motor),
# t = theta / 100 degC; P_i = x^T Q_i x in W.
LOSS_FEATURES = {"sf": 2, "rt": 3, "pm": 3, "st": 3, "wd": 4, "ew": 4}


MAX_SPEED_KNOTS = 32          # knots of a speed-dependent loss table
SPEED_KNOTS = 8               # ... as identified by default (``core.identify``)


@dataclass(frozen=True)
class NodeLosses:
    """Q_i of eq. (16) in W over normalised features (see LOSS_FEATURES), per motor, as a table
    over the motor speed: at ``speed_grid_radps`` (K increasing knots) each node holds K
    positive semidefinite matrices, stored one after the other, row by row (K n*n values: a
    ROS 2 parameter cannot be a nested list). Between knots Q_i(omega) passes from one
    knot's matrices to the next along a smooth step (``models.motor.speed_weights``: a
    continuous slope) and beyond the outer knots it is held, so it is a convex combination of
    PSD matrices, PSD at every speed. One knot is the thesis' single Q_i for all speeds.
    ``temperature_coeff_perK`` beta_i multiplies a node's loss by 1 + beta_i (theta_i - 20
    degC), as copper's resistance does (zero, the default, is the thesis' form)."""

    speed_grid_radps: tuple[float, ...] = spec((0.0,), "rad/s", ge=0, doc=(
        "motor speeds of the loss table (increasing; one value: one Q_i for all speeds)"))
    temperature_coeff_perK: NodeTemperatureCoefficients = field(
        default_factory=NodeTemperatureCoefficients)
    power_terms_W: NodePowerTerms = field(default_factory=NodePowerTerms)
    sf: Matrix = spec((
        30.0937, 44.0383, 44.0383, 261.254),
        "W")
    rt: Matrix = spec((
        156.047, -45.451, 7.38657, -45.451, 13.9662, -8.95214, 7.38657, -8.95214, 63.9074),
        "W")
    pm: Matrix = spec((
        36.0361, -120.432, -2.80114, -120.432, 498.736, 3.39392, -2.80114, 3.39392, 59.0164),
        "W")
    st: Matrix = spec((
        624.187, -181.804, 29.5463, -181.804, 55.8647, -35.8085, 29.5463, -35.8085, 255.629),
        "W")
    wd: Matrix = spec((
        1353.5, -1936.58, -104.855, -504.583, -1936.58, 2784.38, 6.42426, 715.209, -104.855,
        6.42426, 1534.37, 110.827, -504.583, 715.209, 110.827, 191.485),
        "W")
    ew: Matrix = spec((
        1410.23, -1855.3, -221.085, -264.215, -1855.3, 2525.51, -0.712227, 324.718, -221.085,
        -0.712227, 1453.0, 85.7567, -264.215, 324.718, 85.7567, 58.562),
        "W")

    def __post_init__(self) -> None:
        import numpy as np
        grid = self.speed_grid_radps
        if len(grid) > MAX_SPEED_KNOTS:
            raise ConfigError(f"thermal.losses.speed_grid_radps: has {len(grid)} knots; "
                              f"allowed: at most {MAX_SPEED_KNOTS}")
        if any(b <= a for a, b in zip(grid, grid[1:])):
            raise ConfigError(f"thermal.losses.speed_grid_radps = {list(grid)}; allowed: "
                              "strictly increasing speeds")
        knots = len(grid)
        for node, size in LOSS_FEATURES.items():
            q = getattr(self, node)
            if len(q) != knots * size * size:
                each = f"{knots} {size}x{size} matrices" if knots > 1 else f"a {size}x{size} matrix"
                raise ConfigError(f"thermal.losses.{node}: has {len(q)} values; allowed: {each} "
                                  f"as {knots * size * size} values, row by row (features "
                                  f"{LOSS_FEATURES_DOC[node]}, one matrix per speed of "
                                  "speed_grid_radps)")
            for j, arr in enumerate(self.matrices(node)):
                which = f"thermal.losses.{node}" + (f" (matrix {j + 1} of {knots}, at "
                                                    f"{grid[j]:g} rad/s)" if knots > 1 else "")
                big = max(1.0, np.abs(arr).max())
                if not np.allclose(arr, arr.T, rtol=0, atol=1e-9 * big):
                    raise ConfigError(f"{which}: must be symmetric")
                low = float(np.linalg.eigvalsh(arr).min())
                if low < -1e-9 * big:
                    raise ConfigError(f"{which}: smallest eigenvalue {low:.4g}; allowed: a "
                                      "positive semidefinite matrix (eq. (16))")
            terms = getattr(self.power_terms_W, node)
            if len(terms) not in (POWER_TERMS, POWER_TERMS * knots):
                raise ConfigError(f"thermal.losses.power_terms_W.{node}: has {len(terms)} "
                                  f"values; allowed: {POWER_TERMS * knots}, a pair (h, p^4) "
                                  "for each speed of speed_grid_radps, or one pair for all")

    @property
    def speed_dependent(self) -> bool:
        """Whether Q_i changes with the motor speed (more than one knot)."""
        return len(self.speed_grid_radps) > 1

    @property
    def temperature_dependent(self) -> bool:
        """Whether a node's loss carries a resistance-like factor of its own temperature."""
        return any(c > 0 for c in self.temperature_coeff_perK.as_tuple())

    @property
    def power_shaped(self) -> bool:
        """Whether any node's loss has a power term beside its quadratic form."""
        return any(any(getattr(self.power_terms_W, n)) for n in NODE_NAMES)

    def power_coefficients(self, node: str):
        """The power terms' coefficients at each knot, (K, POWER_TERMS) [W] (one pair given:
        the same at every knot)."""
        import numpy as np
        c = np.reshape(np.array(getattr(self.power_terms_W, node), dtype=float),
                       (-1, POWER_TERMS))
        return np.repeat(c, len(self.speed_grid_radps), axis=0) if len(c) == 1 else c

    def matrices(self, node: str):
        """Q_i at each knot of ``speed_grid_radps``, (K, n, n) [W]."""
        import numpy as np
        size = LOSS_FEATURES[node]
        return np.reshape(np.array(getattr(self, node), dtype=float), (-1, size, size))

    def scaled(self, scale) -> NodeLosses:
        """Each node's loss times its scale alpha_i (6,) >= 0: its Q_i (alpha_i Q_i stays
        PSD) and its power terms."""
        times = lambda a, vals: tuple(float(a) * x for x in vals)  # noqa: E731
        terms = NodePowerTerms(**{n: times(a, getattr(self.power_terms_W, n))
                                  for n, a in zip(NODE_NAMES, scale)})
        return dataclasses.replace(self, power_terms_W=terms,
                                   **{n: times(a, getattr(self, n))
                                      for n, a in zip(NODE_NAMES, scale)})

    @staticmethod
    def flat(matrices) -> Matrix:
        """The field value of a square matrix or a stack of them (row-major tuple)."""
        import numpy as np
        return tuple(float(x) for x in np.asarray(matrices, dtype=float).ravel())


LOSS_FEATURES_DOC = {"sf": "[1, w]", "rt": "[1, w, p]", "pm": "[1, w, p]", "st": "[1, w, p]",
                     "wd": "[1, w, p, t]", "ew": "[1, w, p, t]"}


@dataclass(frozen=True)
class ThermalParams:
    """Six-node lumped thermal network of one motor (thesis II-D, eqs. (16)-(19))."""

    coolant_temperature_degC: float = spec(60.0, "degC", gt=-50, lt=150, doc="theta_inf")
    capacity_JpK: NodeValues = _node_values(sf=1378.59, rt=3781.6, pm=674.08, st=6021.04,
                                            wd=1651.9, ew=523.134)
    limit_degC: NodeValues = _node_values(sf=170.0, rt=170.0, pm=120.0, st=170.0, wd=200.0,
                                          ew=200.0)
    margin_degC: NodeMargins = field(default_factory=lambda: NodeMargins(
        sf=0.5, rt=0.5, pm=0.5, st=0.5, wd=0.5, ew=0.5))
    margin_floor_degC: float = spec(0.5, "degC", ge=0, le=50,
                                    doc="no node is planned closer to its limit than this")
    averaged_force_fraction: float = spec(0.25, "", ge=0, le=2,
                                          doc="the SOCPs charge a cell the average of its loss "
                                              "where the force along vbar changes by more "
                                              "than this of its largest (0: every cell)")
    conductance_WpK: Conductances = field(default_factory=lambda: Conductances(
        sf_rt=30.4052, rt_pm=40.5163, rt_st=5.97589, st_wd=180.131, wd_ew=10.0226, st_inf=353.926))
    losses: NodeLosses = field(default_factory=NodeLosses)



@dataclass(frozen=True)
class PlantMotorParams:
    """The reference IPM motor of the plant (d-q model, per motor); see core/plant.py."""

    pole_pairs: int = spec(4, "", ge=1)
    flux_linkage_Wb: float = spec(0.08, "Wb", gt=0, doc="magnet flux linkage psi_m")
    inductance_d_H: float = spec(2.0e-4, "H", gt=0)
    inductance_q_H: float = spec(4.5e-4, "H", gt=0)
    max_current_A: float = spec(430.0, "A", gt=0, doc="peak phase current")
    dc_voltage_V: float = spec(330.0, "V", gt=0, doc="inverter DC link; phase limit U/sqrt(3)")
    resistance_20C_Ohm: float = spec(0.0065, "Ohm", gt=0, doc="phase resistance at 20 degC")
    copper_temperature_coeff_perK: float = spec(0.00393, "1/K", ge=0, lt=0.01)
    ac_factor_at_max_speed: float = spec(2.5, "", ge=1, doc="AC/DC resistance at max speed")
    end_winding_copper_fraction: float = spec(0.4, "", gt=0, lt=1)
    stator_hysteresis_WpHz: float = spec(1.0, "W/Hz", ge=0, doc="at magnet flux")
    stator_eddy_WpHz2: float = spec(2.5e-3, "W/Hz^2", ge=0, doc="at magnet flux")
    rotor_iron_fraction: float = spec(0.25, "", ge=0, doc="rotor iron loss / stator's")
    magnet_eddy_WpHz2: float = spec(5.0e-4, "W/Hz^2", ge=0, doc="at zero current")
    bearing_friction_Nm: float = spec(0.25, "N*m", ge=0)
    windage_Ws3: float = spec(1.3e-7, "W*s^3", ge=0, doc="P = k omega^3")


@dataclass(frozen=True)
class PlantBatteryParams:
    """The plant's battery: open-circuit voltage over state of energy, internal resistance."""

    capacity_J: float = spec(50e6, "J", gt=0, doc="energy at SoE = 1")
    cells_in_series: int = spec(192, "", ge=1)
    cell_ocv_V: tuple[float, ...] = spec(
        (3.0, 3.45, 3.55, 3.62, 3.68, 3.74, 3.82, 3.9, 3.98, 4.08, 4.2), "V",
        doc="cell open-circuit voltage at SoE 0, 0.1, ..., 1 (NMC-like)")
    internal_resistance_Ohm: float = spec(0.06, "Ohm", gt=0, doc="whole pack")

    def __post_init__(self) -> None:
        v = self.cell_ocv_V
        if len(v) < 2 or any(b <= a for a, b in zip(v, v[1:])) or v[0] <= 0:
            raise ConfigError("plant.battery.cell_ocv_V: allowed: at least 2 positive, "
                              "strictly increasing voltages (SoE 0 ... 1)")


@dataclass(frozen=True)
class PlantThermalParams:
    """The plant's six-node network (same topology as the planner's, its own coefficients;
    its losses come from the motor model, not from Q_i)."""

    coolant_temperature_degC: float = spec(60.0, "degC", gt=-50, lt=150)
    capacity_JpK: NodeValues = _node_values(sf=1400.0, rt=3700.0, pm=700.0, st=6900.0,
                                            wd=1500.0, ew=500.0)
    limit_degC: NodeValues = _node_values(sf=170.0, rt=170.0, pm=120.0, st=170.0, wd=200.0,
                                          ew=200.0)
    conductance_WpK: Conductances = field(default_factory=Conductances)


@dataclass(frozen=True)
class PlantParams:
    """The time-domain reference plant (core/plant.py): its own motor, network and battery."""

    motor: PlantMotorParams = field(default_factory=PlantMotorParams)
    thermal: PlantThermalParams = field(default_factory=PlantThermalParams)
    coolant_convection_coeff_perK: float = spec(0.0, "1/K", ge=0, lt=0.05,
                                                doc="k_st,inf grows by this per K of "
                                                    "stator rise")
    loss_scale: NodeValues = _node_values(sf=1.0, rt=1.0, pm=1.0, st=1.0, wd=1.0, ew=1.0)
    battery: PlantBatteryParams = field(default_factory=PlantBatteryParams)

@dataclass(frozen=True)
class TrackParams:
    name: str = spec("le_mans", doc="authored track name or path of a track file")
    ds_m: float = spec(10.0, "m", gt=0, le=200, doc="grid step of the space domain")
    curvature_smoothing_m: float = spec(15.0, "m", ge=0, le=500,
                                        doc="Gaussian smoothing of centreline curvature")


@dataclass(frozen=True)
class SolverParams:
    max_iterations: int = spec(200, "", ge=1, doc="interior-point iteration limit")
    tolerance: float = spec(1e-8, "", gt=0, lt=1e-2, doc="Clarabel gap and feasibility tolerance")
    verbose: bool = spec(False, doc="print the solver log")
    iterative_refinement: bool = spec(False, doc="Clarabel's iterative refinement of each "
                                      "KKT solve: off is 1.7x faster here at equal accuracy")
    energy_weight_s_per_MJ: float = spec(1e-3, "s/MJ", ge=0, le=0.01,
                                         doc="tie-break price on energy: tight relaxations")
    loss_weight_s_per_MJ: float = spec(1e-3, "s/MJ", ge=0, le=0.1,
                                       doc="tie-break price on motor heat (Problem 3)")
    nlp_max_iterations: int = spec(500, "", ge=1, doc="IPOPT iteration limit (Problem 1)")


@dataclass(frozen=True)
class AlgorithmParams:
    """Algorithm 1 (thesis II-F): iterate Problem 3 on the speed of the previous solve."""

    tolerance_mps: float = spec(1e-3, "m/s", gt=0, doc="eps_v on ||v - vbar||_inf")
    tolerance_degC: float = spec(0.05, "degC", gt=0, doc=(
        "on ||theta - thetabar||_inf, the temperatures temperature-dependent losses are "
        "read at (thermal.losses.temperature_coeff_perK)"))
    tolerance_loss_fraction: float = spec(1e-3, "", gt=0, lt=1, doc=(
        "on the loss table's reading (thermal.losses.speed_grid_radps): the heat a node is "
        "charged over the lap at the ratio the table was read at against at the plan's own "
        "ratio, max over nodes of sum |difference| / the lap's heat"))
    max_iterations: int = spec(12, "", ge=1, doc="Problem 3 solves at most")
    anderson_memory: int = spec(2, "", ge=0, le=5,
                                doc="Anderson acceleration memory; 0 = the thesis' vbar <- v")


@dataclass(frozen=True)
class PlannerNodeParams:
    """The online planner (``planner`` node): receding-horizon Algorithm 1 and its setpoints."""

    setpoint_rate_hz: float = spec(50.0, "Hz", gt=0, le=1000, doc="setpoint publishing rate")
    diagnostics_rate_hz: float = spec(2.0, "Hz", gt=0, le=100, doc="/diagnostics rate")
    ds_m: float = spec(10.0, "m", gt=0, le=200, doc="grid step of the online plan")
    horizon_m: float = spec(0.0, "m", ge=0,
                            doc="plan length from the car; 0 = one lap (long-run condition)")
    near_m: float = spec(1500.0, "m", ge=0, doc="the horizon's first stretch, on the "
                         "planner grid (ds_m); beyond it cells of far_ds_m")
    far_ds_m: float = spec(90.0, "m", ge=0, le=1000, doc="cell length beyond near_m (a "
                           "multiple of ds_m, rounded); 0 or <= ds_m = ds_m everywhere")
    replan_period_s: float = spec(1.0, "s", ge=0, doc="least time between replan starts")
    replan_iterations: int = spec(1, "", ge=1, le=20,
                                  doc="Problem 3 solves per replan (warm-started)")
    input_timeout_s: float = spec(0.5, "s", gt=0, doc="an input older than this is stale")
    plan_timeout_s: float = spec(30.0, "s", gt=0,
                                 doc="a plan older than this is replaced by the reference")
    position_jump_m: float = spec(30.0, "m", gt=0,
                                  doc="a backwards step larger than this (not a lap) is a fault")
    relocalise_after_s: float = spec(1.0, "s", gt=0,
                                     doc="accept a jumped position after it persists this long")
    safe_speed_fraction: float = spec(0.6, "", gt=0, le=1,
                                      doc="target speed / v_max before any plan exists")
    estimate_losses: bool = spec(True, doc="learn a loss scale per node online (EKF) and "
                                 "re-plan with it")
    estimator_scale_noise_per_s: float = spec(2e-5, "1/s", gt=0, le=1e-2,
                                              doc="random walk of the loss scales: how fast "
                                                  "the scale that fits moves with the duty")
    estimator_gate_sigma: float = spec(5.0, "", gt=1, le=100,
                                       doc="a temperature this many sd off is a spike")
    thermal_derate: bool = spec(True, doc="scale the setpoint's force down as a measured "
                                "node temperature nears its limit (motor protection)")
    derate_lookahead_s: float = spec(0.3, "s", ge=0, le=5,
                                     doc="the derate acts on the temperature this far ahead "
                                     "at its measured rate of rise")
    vmax_hold_s: float = spec(0.25, "s", ge=0, le=5,
                              doc="> 0: drive held to what keeps the car at v_max(s) as it "
                                  "comes within this many seconds of the motor's acceleration "
                                  "of it (the rest goes into the brakes); 0 = off")
    stint_laps: int = spec(0, "", ge=0, le=100,
                           doc="race strategy: plan the race as a stint of this many laps "
                               "(replans end on its targets; re-solved at every line); 0 = "
                               "each lap to the long run's state")
    stint_reserve_fraction: float = spec(0.015, "", ge=0, le=0.2,
                                         doc="with one budget for the race "
                                             "(battery.stint_budget_J): the share of it the "
                                             "stint plans keep back until the flag; drive is "
                                             "derated once the battery is down in it")
    start_speed_mps: float = spec(40.0, "m/s", gt=0, le=150,
                                  doc="race strategy: the speed the race starts at the line "
                                      "with (a rolling start), cold and full: the state the "
                                      "first stint plan is made from before the start")


@dataclass(frozen=True)
class SimulatorParams:
    """The ``simulator`` node: the reference plant in time, its sensors and its driver."""

    step_s: float = spec(0.01, "s", gt=0, le=0.1, doc="integration step")
    real_time_factor: float = spec(5.0, "", ge=0, doc="simulated / wall time; 0 = no pacing")
    lockstep: bool = spec(False, doc="advance only on a setpoint for the current time (tests)")
    laps: int = spec(0, "", ge=0, doc="stop after this many laps; 0 = run until stopped")
    start_speed_mps: float = spec(40.0, "m/s", gt=0, doc="rolling start at the line")
    start_temperature_rise_K: float = spec(0.0, "K", ge=0, le=200,
                                           doc="every motor node starts this far above the "
                                               "coolant (0: cold start)")
    clock_rate_hz: float = spec(100.0, "Hz", gt=0, doc="/clock rate")
    position_rate_hz: float = spec(50.0, "Hz", gt=0, doc="track position and speed")
    temperature_rate_hz: float = spec(10.0, "Hz", gt=0, doc="each motor node temperature")
    battery_rate_hz: float = spec(10.0, "Hz", gt=0, doc="battery state")
    noise_seed: int = spec(0, "", ge=0, doc="seed of the sensor noise")
    position_noise_m: float = spec(0.0, "m", ge=0, doc="standard deviation")
    speed_noise_mps: float = spec(0.0, "m/s", ge=0, doc="standard deviation")
    temperature_noise_degC: float = spec(0.0, "degC", ge=0, doc="standard deviation")
    setpoint_timeout_s: float = spec(0.5, "s", gt=0, doc="then the safe driver takes over")
    fallback_speed_fraction: float = spec(0.6, "", gt=0, le=1,
                                          doc="safe driver: target speed / v_max")
    fallback_torque_fraction: float = spec(0.5, "", gt=0, le=1,
                                           doc="safe driver: torque / envelope")


@dataclass(frozen=True)
class Config:
    vehicle: VehicleParams = field(default_factory=VehicleParams)
    transmission: TransmissionParams = field(default_factory=TransmissionParams)
    motor: MotorParams = field(default_factory=MotorParams)
    battery: BatteryParams = field(default_factory=BatteryParams)
    thermal: ThermalParams = field(default_factory=ThermalParams)
    track: TrackParams = field(default_factory=TrackParams)
    solver: SolverParams = field(default_factory=SolverParams)
    algorithm: AlgorithmParams = field(default_factory=AlgorithmParams)
    plant: PlantParams = field(default_factory=PlantParams)
    planner: PlannerNodeParams = field(default_factory=PlannerNodeParams)
    simulator: SimulatorParams = field(default_factory=SimulatorParams)

    def __post_init__(self) -> None:
        for prefix, th in (("thermal", self.thermal), ("plant.thermal", self.plant.thermal)):
            self._check_limits(prefix, th)
        mot = self.plant.motor
        if mot.inductance_q_H <= mot.inductance_d_H:
            raise ConfigError(f"plant.motor.inductance_q_H = {mot.inductance_q_H:g} H; allowed: "
                              "above plant.motor.inductance_d_H (an IPM motor has L_q > L_d)")
        self._check_transmission()
        if self.battery.stint_budget_J > 0 and self.planner.stint_laps == 0:
            raise ConfigError(f"battery.stint_budget_J = {self.battery.stint_budget_J:g} J "
                              "with planner.stint_laps = 0; allowed: a stint budget for a race "
                              "planned as a stint (planner.stint_laps > 0, race --stint), or 0")

    @staticmethod
    def _check_limits(prefix: str, th) -> None:
        for node in NODE_NAMES:
            lim = getattr(th.limit_degC, node)
            if lim <= th.coolant_temperature_degC:
                raise ConfigError(f"{prefix}.limit_degC.{node} = {lim:g} degC; allowed: above "
                                  f"{prefix}.coolant_temperature_degC = "
                                  f"{th.coolant_temperature_degC:g} degC")
            margin = getattr(getattr(th, "margin_degC", None), node, 0.0)
            margin = max(margin, getattr(th, "margin_floor_degC", 0.0))
            if lim - margin <= th.coolant_temperature_degC:
                raise ConfigError(f"{prefix}.margin_degC.{node} = {margin:g} degC leaves no "
                                  f"room below the {lim:g} degC limit above the coolant; "
                                  f"allowed: below {lim - th.coolant_temperature_degC:g}")

    def _check_transmission(self) -> None:
        fgt, cvt = self.transmission.fgt, self.transmission.cvt
        if fgt.gear_ratio_min >= fgt.gear_ratio_max:
            raise ConfigError(f"transmission.fgt.gear_ratio_min = {fgt.gear_ratio_min:g} must be "
                              f"below transmission.fgt.gear_ratio_max = {fgt.gear_ratio_max:g}")
        if cvt.gear_ratio_max_min >= cvt.gear_ratio_max_max:
            raise ConfigError("transmission.cvt.gear_ratio_max_min must be below "
                              "transmission.cvt.gear_ratio_max_max")
        if self.vehicle.mass_kg + cvt.extra_mass_kg <= 0:
            raise ConfigError(f"transmission.cvt.extra_mass_kg = {cvt.extra_mass_kg:g} leaves a "
                              "CVT car without positive mass")

    # Derived quantities used by the models -------------------------------------------------
    @property
    def mass_kg(self) -> float:
        """Total mass of the car with the selected transmission."""
        return self.vehicle.mass_kg + self.transmission.selected.extra_mass_kg

    @property
    def drivetrain_efficiency(self) -> float:
        """eta of (6), (11): the EM-to-wheel efficiency of the selected transmission."""
        return self.transmission.selected.efficiency


# --------------------------------------------------------------------------------------------
# Loading and validation
# --------------------------------------------------------------------------------------------

def _check_value(source: str, path: str, value: Any, ftype: Any, meta: Mapping[str, Any]) -> Any:
    where = f"{source}: {path}"
    optional = False
    origin = typing.get_origin(ftype)
    if origin in (typing.Union, getattr(__import__("types"), "UnionType", None)):
        args = [a for a in typing.get_args(ftype) if a is not type(None)]
        optional = len(args) < len(typing.get_args(ftype))
        ftype = args[0]
    if value is None:
        if optional:
            return None
        raise ConfigError(f"{where} is empty; allowed: {_describe(ftype, meta)}")
    if ftype is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where} = {show(value)}; allowed: true or false")
        return value
    if ftype is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where} = {show(value)}; allowed: {_describe(ftype, meta)}")
        if meta.get("choices") and value not in meta["choices"]:
            raise ConfigError(f"{where} = {show(value)}; allowed: {_allowed(meta)}")
        return value
    if typing.get_origin(ftype) is tuple:
        (elem, dots) = (typing.get_args(ftype) + (None,))[:2]
        if not isinstance(value, (list, tuple)) or not (value or meta.get("empty")):
            raise ConfigError(f"{where} = {show(value)}; allowed: a "
                              f"{'' if meta.get('empty') else 'non-empty '}list")
        return tuple(_check_value(source, f"{path}[{i}]", v, elem, meta)
                     for i, v in enumerate(value))
    if ftype in (float, int):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{where} = {show(value)} is not a number; allowed: "
                              f"{_allowed(meta)}")
        if ftype is int and ((isinstance(value, float) and not value.is_integer())
                             or not abs(value) <= MAX_INT):
            raise ConfigError(f"{where} = {show(value)}; allowed: an integer of at most "
                              f"{MAX_INT:g}, {_allowed(meta)}")
        if not math.isfinite(value):
            raise ConfigError(f"{where} = {show(value)}; allowed: {_allowed(meta)} (finite)")
        bad = ((meta.get("gt") is not None and not value > meta["gt"])
               or (meta.get("ge") is not None and not value >= meta["ge"])
               or (meta.get("lt") is not None and not value < meta["lt"])
               or (meta.get("le") is not None and not value <= meta["le"]))
        if bad:
            raise ConfigError(f"{where} = {show(value)}; allowed: {_allowed(meta)}")
        return ftype(value)
    raise TypeError(f"unsupported config field type {ftype!r} at {path}")  # programming error


def _describe(ftype: Any, meta: Mapping[str, Any]) -> str:
    if ftype is str:
        return _allowed(meta) if meta.get("choices") else "a string"
    if ftype is bool:
        return "true or false"
    return _allowed(meta)


def from_mapping(cls: type, data: Any, source: str, prefix: str = "") -> Any:
    """Build dataclass ``cls`` from a mapping, validating every key (recursively)."""
    if not isinstance(data, Mapping):
        raise ConfigError(f"{source}: {prefix.rstrip('.') or 'top level'} must be a mapping "
                          f"of fields, got {type(data).__name__}")
    hints = typing.get_type_hints(cls)
    names = [f.name for f in dataclasses.fields(cls)]
    for key in data:
        if key not in names:
            raise ConfigError(f"{source}: unknown key {prefix}{str(key)[:60]}; allowed keys here: "
                              + ", ".join(names))
    kwargs = {}
    for f in dataclasses.fields(cls):
        path = prefix + f.name
        if f.name not in data:
            raise ConfigError(f"{source}: missing field {path}")
        ftype = hints[f.name]
        if dataclasses.is_dataclass(ftype):
            kwargs[f.name] = from_mapping(ftype, data[f.name], source, path + ".")
        else:
            kwargs[f.name] = _check_value(source, path, data[f.name], ftype, f.metadata)
    try:
        return cls(**kwargs)
    except ConfigError as exc:
        raise ConfigError(f"{source}: {exc}") from None


def to_mapping(obj: Any) -> dict:
    """The inverse of :func:`from_mapping`: nested plain dicts in the YAML's own structure."""
    return dataclasses.asdict(obj)


def unwrap_ros_params(data: Any) -> Any:
    """Accept the ROS 2 params-file layout ``{node_or_/**: {ros__parameters: {...}}}``."""
    if isinstance(data, Mapping) and len(data) == 1:
        (inner,) = data.values()
        if isinstance(inner, Mapping) and set(inner) == {"ros__parameters"}:
            return inner["ros__parameters"]
    return data


def default_config_path() -> Path:
    """The packaged default YAML (source tree or installed share/ directory)."""
    from lap_planner.resources import resource_path
    return resource_path("config", "default.yaml")


def load_config(path: str | Path | None = None) -> Config:
    """Load and validate a YAML config; ``None`` loads the packaged default."""
    path = Path(path) if path is not None else default_config_path()
    data = load_yaml_file(path, MAX_CONFIG_BYTES, "config file", ConfigError)
    return from_mapping(Config, unwrap_ros_params(data), str(path))


def config_yaml(cfg: Config, header: str = "") -> str:
    """``cfg`` as a YAML file in the ROS 2 params-file layout that ``load_config`` (and a
    node's ``--params-file``) reads back as the same configuration; ``header`` lines become
    comments at the top. Tuples are written as lists, every float with a point or an
    exponent so that the ROS 2 parser reads it as a double."""
    import yaml

    class Dumper(yaml.SafeDumper):
        pass

    def plain(obj):
        if isinstance(obj, dict):
            return {k: plain(v) for k, v in obj.items()}
        if isinstance(obj, tuple | list):
            return [plain(v) for v in obj]
        return obj

    def double(dumper, value):
        text = repr(float(value))
        if "e" in text and "." not in text:
            text = text.replace("e", ".0e")
        return dumper.represent_scalar("tag:yaml.org,2002:float", text)

    Dumper.add_representer(float, double)
    body = yaml.dump({"/**": {"ros__parameters": plain(to_mapping(cfg))}}, Dumper=Dumper,
                     sort_keys=False, default_flow_style=None, width=100)
    comments = "".join(f"# {line}\n" for line in header.splitlines())
    return comments + body


def with_overrides(cfg: Config, overrides: Mapping[str, Any], source: str = "command line"
                   ) -> Config:
    """A copy of ``cfg`` with dotted-path overrides (``{"battery.energy_budget_J": 3e7}``),
    validated exactly like the file."""
    data = to_mapping(cfg)
    for dotted, value in overrides.items():
        node = data
        *parents, leaf = dotted.split(".")
        for key in parents:
            node = node.get(key) if isinstance(node, dict) else None
            if node is None:
                break
        if not isinstance(node, dict) or leaf not in node:
            raise ConfigError(f"{source}: unknown setting {dotted}")
        node[leaf] = value
    return from_mapping(Config, data, source)


def iter_values(cfg: Any, prefix: str = ""):
    """Yield (dotted name, value) for every leaf field of a configuration."""
    for name, _ in iter_fields(type(cfg)):
        value = cfg
        for part in name.split("."):
            value = getattr(value, part)
        yield prefix + name, value


def iter_fields(cls: type = Config, prefix: str = ""):
    """Yield (dotted name, dataclasses.Field) for every leaf field: used to declare ROS
    parameters and to check the YAML against the dataclass defaults."""
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        if dataclasses.is_dataclass(hints[f.name]):
            yield from iter_fields(hints[f.name], prefix + f.name + ".")
        else:
            yield prefix + f.name, f
