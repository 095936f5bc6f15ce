"""App parameter specifications (firmware_py.params): one check, used by the app at construction
and by the scenario loader at load; and the CLI's bad-input exits."""
from __future__ import annotations

import random

import pytest

from firmware_py import app as fw_app
from firmware_py import params as P
from firmware_py.__main__ import main as firmware_main
from firmware_py.apps import load_all
from tools.cli import main as cli_main
from tools.scenario import ScenarioError, builtin_scenarios, dump_toml, geometry_of, load_scenario

load_all()
APPS = sorted(fw_app.APPS)


def test_every_builtin_app_has_a_spec_its_defaults_satisfy():
    for name in APPS:
        cls = fw_app.APPS[name]
        assert isinstance(cls.PARAMS, P.ParamSpec), name
        assert set(cls.PARAMS.params) == set(cls.DEFAULTS), name
        assert cls.PARAMS.merge({}) == cls.DEFAULTS, name


def test_spec_names_the_key_the_allowed_values_and_the_closest_choice():
    spec = fw_app.get_app("rf-polygon").PARAMS
    with pytest.raises(P.ParamError) as e:
        spec.check("heading_mode", "vectr")
    assert (e.value.key, e.value.hint) == ("heading_mode", "vector")
    assert "one of 'vector', 'angle_sum'" in str(e.value) and "did you mean 'vector'" in str(e.value)
    with pytest.raises(P.ParamError) as e:
        spec.check("headng_mode", "vector")
    assert e.value.hint == "heading_mode"
    with pytest.raises(P.ParamError, match=r"expected a finite number > 0"):
        spec.check("edge_m", 0.0)
    with pytest.raises(P.ParamError, match=r"in \[0, 1\]"):
        spec.check("governor_share", 1.5)
    with pytest.raises(P.ParamError, match="true or false"):
        spec.check("avoidance", 1)
    assert spec.check("edge_m", 2) == 2.0 and isinstance(spec.check("edge_m", 2), float)


def test_unit_suffix_gives_non_negative_and_shapes_are_checked():
    spec = P.ParamSpec("x", {"gap_m": 0.1, "gain": 1.0, "pts": [], "n": 3, "mode": "a"},
                       shapes={"pts": "points"}, choices={"mode": ("a", "b")})
    with pytest.raises(P.ParamError, match=">= 0"):
        spec.check("gap_m", -0.1)
    assert spec.check("gain", -5) == -5.0                  # no unit, no range given: any number
    assert spec.check("pts", [[1, 2], [3, 4.5]]) == [[1, 2], [3, 4.5]]
    for bad in ([1, 2], [[1, 2, 3]], [[1, True]], "ab", [[1, float("nan")]]):
        with pytest.raises(P.ParamError, match=r"\[x, y\] points"):
            spec.check("pts", bad)
    with pytest.raises(P.ParamError, match="an integer"):
        spec.check("n", 3.0)
    with pytest.raises(ValueError, match="rules for unknown parameters"):
        P.ParamSpec("x", {"a": 1.0}, ranges={"b": P.POSITIVE})
    with pytest.raises(P.ParamError):                       # a default outside its own rules
        P.ParamSpec("x", {"a_m": -1.0})


@pytest.mark.parametrize("name", APPS)
def test_loader_and_firmware_agree_on_every_parameter(name):
    """For random values of every parameter, the scenario loader accepts exactly what the app's
    constructor accepts (the same code decides), and each rejection is a ScenarioError/ParamError."""
    cls = fw_app.APPS[name]
    scenario = next(s for s in builtin_scenarios() if load_scenario(s).app.name == name)
    sc = load_scenario(scenario)
    rng = random.Random(name)
    values = [0, -1, 1.5, -0.5, 2, 7, True, "vector", "x", [], [[0, 0]], [1, 2], float("inf")]
    for key in rng.sample(sorted(cls.DEFAULTS), min(12, len(cls.DEFAULTS))):
        for v in rng.sample(values, 4):
            try:
                cls.validate_params({**sc.app.params, key: v}, sc.run.robots)
                cls(0, sc.run.robots, {**sc.app.params, key: v}, geometry_of(sc.robot), random.Random(0))
                fw_ok = True
            except ValueError:
                fw_ok = False
            text = f"app.params.{key}={dump_toml({'v': v}).split(' = ', 1)[1].strip()}"
            try:
                load_scenario(scenario, [text])
                load_ok = True
            except ScenarioError as exc:
                load_ok = False
                assert "app.params" in str(exc)
            assert load_ok == fw_ok, (name, key, v)


def test_bad_app_value_fails_at_load_naming_file_key_allowed_and_hint():
    with pytest.raises(ScenarioError) as e:
        load_scenario("polygon", ["app.params.heading_mode=vectr"])
    msg = str(e.value)
    assert msg.startswith("polygon.toml (--set app.params.heading_mode=vectr): ")
    assert "app.params.heading_mode must be one of 'vector', 'angle_sum', got 'vectr'" in msg
    assert msg.endswith("did you mean 'vector'?")
    with pytest.raises(ScenarioError, match="leader_id 7 outside 0..2"):
        load_scenario("lft-figure-eight", ["app.params.leader_id=7"])
    with pytest.raises(ScenarioError, match="app.params.slot_min_sep_m: slots violate eq. 9"):
        load_scenario("lft-figure-eight", ["app.params.slot_min_sep_m=5"])
    with pytest.raises(ScenarioError, match="neighbours and offsets need one entry per robot"):
        load_scenario("flores-four", ["app.params.neighbours=[[2], [0, 2], [0, 3]]"])


def test_cli_value_errors_exit_2_before_anything_starts(tmp_path, capsys):
    assert cli_main(["run", "polygon", "--set", "app.params.heading_mode=foo"]) == 2
    assert "app.params.heading_mode must be one of" in capsys.readouterr().err
    for argv in (["run", "polygon", "--burst", "abc"], ["demo", "--burst", "1,2,3"],
                 ["bench", "realtime", "--realtime-robots", "0"], ["bench", "realtime", "--realtime-s", "nan"]):
        with pytest.raises(SystemExit) as e:
            cli_main(argv)
        assert e.value.code == 2, argv
    assert "--burst: takes P,R" in capsys.readouterr().err
    blocker = tmp_path / "file"
    blocker.write_text("")
    assert cli_main(["run", "polygon", "--out", str(blocker / "sub")]) == 2
    assert "cannot create the results folder" in capsys.readouterr().err
    assert cli_main(["sweep", "polygon", "--param", "faults.radio.loss=0", "--out", str(blocker)]) == 2
    assert cli_main(["bench", "realtime", "--realtime-robots", "2000"]) == 2


@pytest.mark.parametrize("extra, what", [
    (["--params", '{"heading_mode": "foo"}'], "heading_mode"), (["--params", "[1]"], "JSON object"),
    (["--app", "nosuch"], "unknown app"), (["--robot-id", "5"], "--robot-id 5"),
    (["--geometry", '{"wheels": 3}'], "--geometry"), (["--rate", "0"], "--rate")])
def test_firmware_command_line_errors_exit_2(extra, what, capsys):
    argv = ["--robot-id", "0", "--run-id", "x", "--n-robots", "4", *extra]
    if "--robot-id" in extra:
        argv = argv[2:]
    with pytest.raises(SystemExit) as e:
        firmware_main(argv)
    assert e.value.code == 2
    assert what in capsys.readouterr().err
