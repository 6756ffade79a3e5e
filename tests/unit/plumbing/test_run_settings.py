"""One source for a run's configuration: the rate and the kinematics come from the scenario's [simulator] table
as the simulator reads it, and the runners hand them to the autopilot; the scenario keys that choose a
parameter are that parameter; the scenario folder comes through the package; the simulator's log columns are
importable without the simulator process."""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

import pytest

from autopilot import config as apconfig
from plumbing import run_settings
from plumbing.scenarios import available, resolve_scenario, scenario_dir
from plumbing.schema import ConfigError
from protocols.kinds import ControllerKind, EstimatorMode, Kinematics
from simulator import config as simconfig

pytestmark = pytest.mark.unit

ROOT = Path(__file__).resolve().parents[3]


def scenario(tmp_path: Path, simulator: str = "", autopilot: str = "", name: str = "s.toml") -> Path:
    path = tmp_path / name
    path.write_text(f"[simulator]\n{simulator}\n[autopilot]\n{autopilot}\n")
    return path


def _value(cmd: list[str], flag: str) -> str:
    return cmd[len(cmd) - 1 - cmd[::-1].index(flag) + 1]  # the last one wins, as argparse takes it


# --- the rate and the kinematics -------------------------------------------------------------------------

def test_the_settings_of_a_scenario_are_the_simulators(tmp_path):
    path = scenario(tmp_path, 'sensor_rate_hz = 500\nkinematics = "paper"\nhold_s = 1.0')
    s = run_settings.read(path)
    home = run_settings.DEFAULT_HOME
    assert s == run_settings.RunSettings(500.0, Kinematics.PAPER, home) == simconfig.load(path).run_settings
    assert s.as_args() == ["--rate", "500.0", "--kinematics", "paper", "--home", "47.397742,8.545594,488.0"]
    empty = scenario(tmp_path, name="empty.toml")
    assert run_settings.read(empty) == run_settings.RunSettings(1000.0, Kinematics.QUATERNION, home)
    assert simconfig.load(empty).run_settings == run_settings.read(empty)
    for name in available():  # the scenarios' own tables
        assert run_settings.read(resolve_scenario(name)) == simconfig.load(resolve_scenario(name)).run_settings


def test_given_settings_win_and_the_scenario_fills_in(tmp_path):
    path = scenario(tmp_path, 'sensor_rate_hz = 500\nkinematics = "paper"')
    assert run_settings.resolve(path, 250.0, "quaternion") == run_settings.RunSettings(250.0, Kinematics.QUATERNION)
    home = run_settings.DEFAULT_HOME  # read with the file; a runner that gives the rate gives --home too
    assert run_settings.resolve(path, None, None) == run_settings.RunSettings(500.0, Kinematics.PAPER, home)
    assert run_settings.resolve(path, 300.0, None) == run_settings.RunSettings(300.0, Kinematics.PAPER, home)
    bad = scenario(tmp_path, 'kinematics = "euler"', name="bad.toml")
    with pytest.raises(ConfigError, match=r"simulator\.kinematics = 'euler' is not valid; accepted: one of "
                                          r"'quaternion', 'paper'"):
        run_settings.resolve(bad, None, None)
    assert run_settings.resolve(bad, 1000.0, "paper").kinematics is Kinematics.PAPER  # given: the file is not read


def test_scenario_run_gives_the_autopilot_the_simulators_rate_and_kinematics(tmp_path):
    from vtav.runner.run import RunSpec, commands

    path = scenario(tmp_path, 'sensor_rate_hz = 500\nkinematics = "paper"')

    def cmds(**spec):
        cfg = simconfig.load(path)
        return commands(RunSpec(str(path), **spec), path, cfg, ControllerKind.SAC, EstimatorMode.IMU, 2.0,
                        tmp_path, 4560), cfg

    (sim, ap), cfg = cmds()
    assert (_value(ap, "--rate"), _value(ap, "--kinematics")) == ("500.0", "paper")
    assert "--rate" not in sim and "--kinematics" not in sim  # the simulator reads its own table
    (sim, ap), cfg = cmds(rate_hz=250.0, kinematics="quaternion")
    assert (_value(ap, "--rate"), _value(ap, "--kinematics")) == ("250.0", "quaternion")
    assert (_value(sim, "--rate"), _value(sim, "--kinematics")) == ("250.0", "quaternion")
    assert (cfg.sensor_rate_hz, cfg.kinematics) == (250.0, Kinematics.QUATERNION)
    assert all(type(a) is str for a in sim + ap)


def test_sitl_gives_the_autopilot_the_simulators_rate_and_kinematics(tmp_path):
    from vtav.runner.sitl import commands

    path = scenario(tmp_path, 'sensor_rate_hz = 400\nkinematics = "paper"\n[simulator.duration_s]\nsac = 0\npid = 0')
    a = argparse.Namespace(scenario=str(path), duration=0.0, instance=3, controller=None, gcs_link=None, zenoh=None)
    sim, ap = commands(a, tmp_path, simconfig.load(path))
    assert (_value(ap, "--rate"), _value(ap, "--kinematics")) == ("400.0", "paper")
    assert "--zenoh-required" in ap and "--rate" not in sim


def test_vtav_sitl_refuses_a_bad_scenario_before_anything_starts(tmp_path, capsys):
    from vtav.runner.sitl import REFUSED, main

    bad = scenario(tmp_path, "sensor_rate_hz = 0")
    assert main(["--scenario", str(bad), "--log-dir", str(tmp_path / "logs"), "--zenoh", "off"]) == REFUSED == 2
    assert "simulator.sensor_rate_hz = 0 is not valid" in capsys.readouterr().err
    assert not (tmp_path / "logs").exists()


def test_the_simulator_prints_the_autopilots_options(tmp_path, capsys):
    from simulator.app import main

    path = scenario(tmp_path, 'sensor_rate_hz = 500\nkinematics = "paper"')
    assert main(["--scenario", str(path), "--print-run-settings"]) == 0
    assert capsys.readouterr().out == "--rate 500.0 --kinematics paper --home 47.397742,8.545594,488.0\n"
    assert main(["--scenario", str(path), "--rate", "250", "--kinematics", "quaternion", "--print-run-settings"]) == 0
    assert capsys.readouterr().out == "--rate 250.0 --kinematics quaternion --home 47.397742,8.545594,488.0\n"
    assert main(["--scenario", "hover", "--print-run-settings"]) == 0
    assert capsys.readouterr().out == "--rate 1000.0 --kinematics quaternion --home 47.397742,8.545594,488.0\n"


# --- scenario keys that are parameters -------------------------------------------------------------------

def test_each_scenario_key_is_its_parameter_in_the_scenario_layer(tmp_path):
    c = apconfig.load(scenario(tmp_path, autopilot='controller = "pid"\nestimator = "truth"\narm = "auto"\n'
                                                   "failsafe = { attitude = false, estimator = true }"))
    assert (c.controller, c.estimator, c.arm) == (ControllerKind.PID, EstimatorMode.TRUTH, "auto")
    assert {k: c.params[k] for k in ("CTL_TYPE", "EST_MODE", "COM_AUTO_ARM", "FS_ATT_EN", "FS_EST_EN")} == \
        {"CTL_TYPE": 1, "EST_MODE": 1, "COM_AUTO_ARM": 1, "FS_ATT_EN": 0, "FS_EST_EN": 1}
    assert (c.attitude_failsafe, c.estimator_failsafe) == (False, True)
    nominal = apconfig.load(resolve_scenario("nominal"))  # the paper's cases switch both monitors off
    assert (nominal.params["FS_ATT_EN"], nominal.params["FS_EST_EN"]) == (0, 0)
    hover = apconfig.load(resolve_scenario("hover"))
    assert (hover.params["FS_ATT_EN"], hover.params["FS_EST_EN"]) == (1, 1)


def test_a_parameter_alone_chooses_the_scenario_value(tmp_path):
    c = apconfig.load(scenario(tmp_path, autopilot="[autopilot.params]\nFS_ATT_EN = 0\nFS_EST_EN = 0\nCTL_TYPE = 1"))
    assert (c.attitude_failsafe, c.estimator_failsafe, c.controller) == (False, False, ControllerKind.PID)
    assert (c.params["FS_ATT_EN"], c.params["FS_EST_EN"]) == (0, 0)


@pytest.mark.parametrize("autopilot, key, says", [
    ('failsafe = { attitude = false }\n[autopilot.params]\nFS_ATT_EN = 1', "FS_ATT_EN",
     "0 (autopilot.failsafe.attitude = false says so; set one of the two)"),
    ('failsafe = { estimator = true }\n[autopilot.params]\nFS_EST_EN = 0', "FS_EST_EN",
     "1 (autopilot.failsafe.estimator = true says so; set one of the two)"),
    ('controller = "pid"\n[autopilot.params]\nCTL_TYPE = 0', "CTL_TYPE",
     "1 (autopilot.controller = 'pid' says so; set one of the two)"),
])
def test_both_forms_with_different_values_are_refused(tmp_path, autopilot, key, says):
    with pytest.raises(ConfigError) as e:
        apconfig.load(scenario(tmp_path, autopilot=autopilot))
    assert e.value.key == f"autopilot.params.{key}" and e.value.accepted == says


def test_the_scenario_keys_table_is_in_the_parameter_docs():
    doc = (ROOT / "docs" / "parameters.md").read_text(encoding="utf-8")
    for sp in apconfig.SCENARIO_PARAMS:
        assert f"| {sp.key} | `{sp.param}` |" in doc


# --- the scenario folder, the simulator's log columns ----------------------------------------------------

def test_scenarios_come_through_the_package_and_protocols_imports_nothing_of_ours():
    from importlib import resources

    assert scenario_dir() == Path(str(resources.files("vtav") / "scenarios"))
    assert {"hover", "nominal", "parametric", "unmodeled"} <= set(available())
    code = ("import sys, plumbing.scenarios, protocols.kinds, plumbing.run_settings, protocols.param_values; "
            "assert not {'vtav', 'simulator', 'autopilot', 'gcs'} & set(sys.modules), sorted(sys.modules)")
    subprocess.run([sys.executable, "-c", code], check=True, cwd=ROOT, timeout=60)


def test_the_runner_reads_the_log_columns_without_the_simulator_process():
    from simulator import app as simapp

    assert simapp.LOG_COLUMNS is simconfig.LOG_COLUMNS
    code = "import sys, vtav.runner.run; assert 'simulator.app' not in sys.modules"
    subprocess.run([sys.executable, "-c", code], check=True, cwd=ROOT, timeout=60)


def test_home_and_ground_reach_the_autopilot(tmp_path):
    """The ground under the start point and whether there is one: read once, passed as --home / --no-ground."""
    path = scenario(tmp_path, "ground = false\n[simulator.sensors]\nhome_lat_deg = 10.5\nhome_alt_amsl_m = -20.0")
    s = run_settings.read(path)
    assert s == simconfig.load(path).run_settings
    assert s.home == (10.5, run_settings.DEFAULT_HOME[1], -20.0) and s.ground is False
    assert _value(s.as_args(), "--home") == "10.5,8.545594,-20.0" and s.as_args()[-1] == "--no-ground"
    assert run_settings.parse_home(_value(s.as_args(), "--home")) == s.home
    for bad in ("1,2", "a,b,c", "91,0,0", "0,0,1e9"):
        with pytest.raises(ValueError, match="accepted"):
            run_settings.parse_home(bad)
