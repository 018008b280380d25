"""Configuration: the YAML, the dataclass defaults and the validation of bad input."""

from __future__ import annotations

import copy
import re

import pytest

from conftest import default_yaml_data, run_cli, write_yaml
from lap_planner.core.errors import ConfigError
from lap_planner.core.params import (Config, from_mapping, iter_fields, load_config,
                                     to_mapping, unwrap_ros_params, with_overrides)


def _leaf(data, dotted):
    for key in dotted.split("."):
        data = data[key]
    return _plain(data)


def _plain(x):
    """Tuples (dataclass) and lists (YAML) compare equal."""
    return [_plain(v) for v in x] if isinstance(x, (list, tuple)) else x


def test_yaml_is_a_ros_params_file_and_matches_dataclass_defaults():
    raw = default_yaml_data()
    assert list(raw) == ["/**"] and list(raw["/**"]) == ["ros__parameters"]
    params = unwrap_ros_params(raw)
    defaults = to_mapping(Config())
    names = [name for name, _ in iter_fields()]
    assert names, "no fields declared"
    for name in names:
        assert _leaf(params, name) == _leaf(defaults, name), name


def test_loaded_default_equals_dataclass_default_and_round_trips():
    cfg = load_config()
    assert cfg == Config()
    assert from_mapping(Config, to_mapping(cfg), "round trip") == cfg


def test_a_written_config_loads_back_as_itself(tmp_path):
    """``config_yaml`` writes what ``load_config`` reads back unchanged: the defaults, and a
    configuration whose floats need an exponent, null values and a header."""
    from conftest import override
    from lap_planner.core.params import config_yaml
    odd = override(Config(), battery__loss_alpha_perW=1e-7, thermal__losses__power_terms_W__ew=
                   [1e-12, 3.0], transmission__fgt__gear_ratio=4.25)
    for cfg in (Config(), odd):
        path = tmp_path / "written.yaml"
        path.write_text(config_yaml(cfg, "a header\nof two lines"))
        assert path.read_text().startswith("# a header\n# of two lines\n/**:")
        assert load_config(path) == cfg


def test_thesis_masses_and_efficiencies(cfg):
    assert cfg.mass_kg == 1342.0 and cfg.drivetrain_efficiency == 0.98
    cvt = with_overrides(cfg, {"transmission.type": "cvt"})
    assert cvt.mass_kg == 1393.0 and cvt.drivetrain_efficiency == 0.96


BAD = [
    ("vehicle.mass_kg", -5.0, "vehicle.mass_kg = -5.0", "> 0 kg"),
    ("vehicle.mass_kg", float("nan"), "vehicle.mass_kg = nan", "finite"),
    ("vehicle.mass_kg", "heavy", "vehicle.mass_kg = 'heavy' is not a number", "> 0 kg"),
    ("motor.count", 1.5, "motor.count = 1.5", "an integer"),
    ("thermal.losses.temperature_coeff_perK.ew", -0.01,
     "thermal.losses.temperature_coeff_perK.ew = -0.01", ">= 0 and <= 0.02 1/K"),
    ("transmission.type", "dct", "transmission.type = 'dct'", "'fgt', 'cvt'"),
    ("transmission.fgt.efficiency", 1.2, "transmission.fgt.efficiency = 1.2", "<= 1"),
    ("solver.verbose", "yes", "solver.verbose = 'yes'", "true or false"),
]


@pytest.mark.parametrize("field,value,said,allowed", BAD, ids=[b[0] + "=" + repr(b[1])
                                                              for b in BAD])
def test_bad_value_exits_2_with_one_line(tmp_path, capsys, field, value, said, allowed):
    data = default_yaml_data()
    parent = data["/**"]["ros__parameters"]
    *path, leaf = field.split(".")
    for key in path:
        parent = parent[key]
    parent[leaf] = value
    f = write_yaml(tmp_path / "bad.yaml", data)
    code, out, err = run_cli(["solve", "--out", tmp_path / "o", "--config", f], capsys)
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert str(f) in lines[0] and said in lines[0] and allowed in lines[0], lines[0]
    assert not (tmp_path / "o" / "summary.json").exists()


def test_missing_field(tmp_path, capsys):
    data = default_yaml_data()
    del data["/**"]["ros__parameters"]["battery"]["aux_power_W"]
    f = write_yaml(tmp_path / "missing.yaml", data)
    code, _, err = run_cli(["solve", "--out", tmp_path, "--config", f], capsys)
    assert code == 2 and len(err.strip().splitlines()) == 1
    assert "missing field battery.aux_power_W" in err and str(f) in err


def test_unknown_key(tmp_path, capsys):
    data = default_yaml_data()
    data["/**"]["ros__parameters"]["vehicle"]["mass_lb"] = 3000
    f = write_yaml(tmp_path / "unknown.yaml", data)
    code, _, err = run_cli(["solve", "--out", tmp_path, "--config", f], capsys)
    assert code == 2 and "unknown key vehicle.mass_lb" in err and "mass_kg" in err


def test_unreadable_and_invalid_yaml(tmp_path, capsys):
    code, _, err = run_cli(["solve", "--out", tmp_path, "--config", tmp_path / "nope.yaml"],
                           capsys)
    assert code == 2 and "nope.yaml" in err and "cannot read" in err
    f = tmp_path / "broken.yaml"
    f.write_text("vehicle: {mass_kg: [1, \n")
    code, _, err = run_cli(["solve", "--out", tmp_path, "--config", f], capsys)
    assert code == 2 and "not valid YAML" in err and len(err.strip().splitlines()) == 1


def test_cross_field_check():
    data = copy.deepcopy(to_mapping(Config()))
    data["transmission"]["fgt"]["gear_ratio_min"] = 20.0
    with pytest.raises(ConfigError, match="gear_ratio_min"):
        from_mapping(Config, data, "x.yaml")


def test_command_line_override_is_validated(tmp_path, capsys):
    code, _, err = run_cli(["solve", "--out", tmp_path, "--energy-mj", "-3"], capsys)
    assert code == 2 and "--energy-mj" in err and "battery.energy_budget_J" in err
    code, _, err = run_cli(["solve", "--out", tmp_path, "--ds-m", "0"], capsys)
    assert code == 2 and "track.ds_m" in err
    code, _, err = run_cli(["solve", "--out", tmp_path, "--transmission", "dct"], capsys)
    assert code == 2 and len(err.strip().splitlines()) == 1


@pytest.mark.parametrize("c1,c2,said", [
    ([10.0, 5.0], [1e5], "power_pieces_c1_Nm has 2 pieces but power_pieces_c2_W has 1"),
    ([-200.0], [1e5], "power piece 0 (c_m1 -200 W/(rad/s), c_m2 100000 W) allows no power"),
    ([1.0] * 17, [1e5] * 17, "at most 16"),
    ([1.0], [-5.0], "motor.power_pieces_c2_W[0] = -5"),
])
def test_power_pieces_are_checked(c1, c2, said):
    data = copy.deepcopy(to_mapping(Config()))
    data["motor"].update(power_pieces_c1_Nm=c1, power_pieces_c2_W=c2)
    with pytest.raises(ConfigError, match=re.escape(said)):
        from_mapping(Config, data, "x.yaml")
    data["motor"].update(power_pieces_c1_Nm=[], power_pieces_c2_W=[])
    assert from_mapping(Config, data, "x.yaml").motor.power_pieces_c1_Nm == ()
