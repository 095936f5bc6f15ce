"""Scenario loading, overrides, validation messages and the TOML round trip."""
from __future__ import annotations

import dataclasses
import math
import tomllib
from pathlib import Path

import pytest
from hypothesis import given, strategies as st

from firmware_py import app as fw_app
from hostsim.spec import RobotSpec
from tools.scenario import (CircleObstacle, PolygonObstacle, Scenario, ScenarioError,
                            builtin_scenarios, dump_toml, load_scenario, parse_set,
                            validate_scenario)


class FakePolygon:
    """Stands in for rf-polygon, so these tests do not depend on the real app's parameters."""
    DEFAULTS = {"edge_m": 1.0, "gain": 0.5, "use_diagonals": True, "steps": 3, "mode": "vector"}


class FakeWander:
    DEFAULTS = {"speed_mps": 0.2}


class FakeBare:
    pass   # no DEFAULTS: takes no parameters


FAKE_APPS = {"rf-polygon": FakePolygon, "wander": FakeWander, "bare": FakeBare}


@pytest.fixture(autouse=True)
def fake_apps(monkeypatch):
    def get_app(name):
        try:
            return FAKE_APPS[name]
        except KeyError:
            raise KeyError(f"unknown app {name!r}") from None
    monkeypatch.setattr(fw_app, "get_app", get_app)
    monkeypatch.setattr(fw_app, "APPS", dict(FAKE_APPS))


def write(tmp_path: Path, text: str, name: str = "test.toml") -> str:
    p = tmp_path / name
    p.write_text(text)
    return str(p)


def error_of(*args, **kwargs) -> str:
    with pytest.raises(ScenarioError) as e:
        load_scenario(*args, **kwargs)
    return str(e.value)


# ---------------------------------------------------------------- built-ins and defaults

def test_builtin_polygon():
    assert "polygon" in builtin_scenarios()
    s = load_scenario("polygon")
    assert s.source == "builtin:polygon" and s.name == "polygon"
    assert (s.run.robots, s.run.duration_s, s.run.clock, s.run.seed) == (8, 60.0, "lockstep", 1)
    assert s.start.mode == "random"
    area = s.start.area
    assert (area[2] - area[0], area[3] - area[1]) == (4.0, 4.0)
    assert s.app.name == "rf-polygon"
    assert (s.formation.shape, s.formation.edge_m) == ("polygon", 1.0)
    assert s.robot == RobotSpec()


def test_builtin_polygon_with_real_app(monkeypatch):
    """The shipped scenario validates against the real registry (once rf-polygon imports)."""
    monkeypatch.undo()   # drop the fake registry of the autouse fixture
    s = load_scenario("polygon")
    assert s.app.params["edge_m"] == s.formation.edge_m == 1.0
    assert validate_scenario(tomllib.loads(dump_toml(s.to_dict()))) == s


def test_empty_file_gives_defaults(tmp_path):
    path = write(tmp_path, "", "my_run.toml")
    s = load_scenario(path)
    assert s == Scenario(name="my_run", app=s.app)
    assert s.source == path
    assert s.app.params == FakePolygon.DEFAULTS
    assert s.run.physics_per_control == 10


def test_dataclasses_are_frozen():
    s = load_scenario("polygon")
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.run.robots = 3  # type: ignore[misc]


def test_int_accepted_for_float_but_bool_not_int(tmp_path):
    s = load_scenario(write(tmp_path, "[run]\nduration_s = 30\n"))
    assert s.run.duration_s == 30.0 and isinstance(s.run.duration_s, float)
    msg = error_of(write(tmp_path, "[run]\nrobots = true\n"))
    assert "run.robots must be an integer in 1..1000, got true" in msg
    msg = error_of(write(tmp_path, "[run]\nduration_s = false\n"))
    assert "run.duration_s must be a finite number > 0, got false" in msg


# ---------------------------------------------------------------- overrides and precedence

def test_set_overrides_at_every_depth():
    s = load_scenario("polygon", ["run.robots=12", "app.params.edge_m=0.8",
                                  "sensors.rab.range_noise_m=0.02", "run.clock=realtime",
                                  "robot.axle_m=0.3", 'world.arena="none"'])
    assert s.run.robots == 12 and s.run.clock == "realtime"
    assert s.app.params["edge_m"] == 0.8
    assert s.formation.edge_m == 0.8            # the shared edge length follows the app's
    assert s.sensors.rab.range_noise_m == 0.02
    assert s.robot.axle_m == 0.3
    assert s.world.arena is None


def test_precedence_cli_over_set_over_file(tmp_path):
    path = write(tmp_path, "[run]\nrobots = 4\nseed = 7\n")
    assert load_scenario(path).run.robots == 4
    assert load_scenario(path, ["run.robots=6"]).run.robots == 6
    s = load_scenario(path, ["run.robots=6", "run.robots=5"], cli={"run.robots": 12,
                                                                   "run.clock": None})
    assert s.run.robots == 12 and s.run.clock == "lockstep" and s.run.seed == 7
    assert load_scenario(path, ["run.robots=6"], cli={"run.robots": None}).run.robots == 6


def test_parse_set():
    assert parse_set("run.robots=12") == ("run.robots", 12)
    assert parse_set(" run.clock = realtime ") == ("run.clock", "realtime")
    assert parse_set("world.arena=[0, 0, 1, 2.5]") == ("world.arena", [0, 0, 1, 2.5])
    assert parse_set("a.b=x=y") == ("a.b", "x=y")
    with pytest.raises(ScenarioError, match="expected key=value"):
        parse_set("run.robots")
    with pytest.raises(ScenarioError, match="expected key=value"):
        parse_set("=3")


def test_set_into_non_table_is_an_error():
    assert "'run.robots' is not a table" in error_of("polygon", ["run.robots.x=1"])


def test_override_errors_name_the_override():
    msg = error_of("polygon", ["run.robtos=3"])
    assert msg == ("polygon.toml (--set run.robtos=3): unknown key 'run.robtos' — "
                   "did you mean 'run.robots'?")
    msg = error_of("polygon", cli={"run.clock": "fast"})
    assert "command line run.clock='fast'" in msg
    assert "run.clock must be one of 'lockstep', 'realtime', got 'fast'" in msg


# ---------------------------------------------------------------- unknown keys, every depth

@pytest.mark.parametrize("text, key, hint", [
    ("[rn]\nrobots = 3\n", "rn", "run"),
    ("[run]\nrobtos = 3\n", "run.robtos", "run.robots"),
    ("[robot]\naxel_m = 0.3\n", "robot.axel_m", "robot.axle_m"),
    ("[sensors.rab]\nrang_m = 3.0\n", "sensors.rab.rang_m", "sensors.rab.range_m"),
    ("[sensors.proximty]\nbeams = 3\n", "sensors.proximty", "sensors.proximity"),
    ("[world]\nobstacles = [{type = \"circle\", center = [0, 0], radus = 1}]\n",
     "world.obstacles[0].radus", "world.obstacles[0].radius"),
    ("[start]\nmod = \"grid\"\n", "start.mod", "start.mode"),
    ("[app.params]\nedgem = 1.0\n", "app.params.edgem", "app.params.edge_m"),
    ("[formation]\nshap = \"none\"\n", "formation.shap", "formation.shape"),
])
def test_unknown_key_suggests(tmp_path, text, key, hint):
    msg = error_of(write(tmp_path, text))
    assert msg == f"{tmp_path / 'test.toml'}: unknown key '{key}' — did you mean '{hint}'?"


def test_unknown_key_without_close_match_lists_allowed(tmp_path):
    msg = error_of(write(tmp_path, "[radio]\nzzz = 1\n"))
    assert "unknown key 'radio.zzz' (allowed: range_m, line_of_sight, path_loss," in msg


def test_app_params_checked_against_app_defaults(tmp_path):
    s = load_scenario(write(tmp_path, '[app]\nname = "wander"\nparams = {speed_mps = 1}\n'))
    assert s.app.params == {"speed_mps": 1.0}
    msg = error_of(write(tmp_path, '[app]\nname = "wander"\nparams = {edge_m = 1.0}\n'))
    assert "unknown key 'app.params.edge_m'" in msg
    msg = error_of(write(tmp_path, '[app]\nname = "bare"\nparams = {x = 1}\n'))
    assert "app 'bare' takes no parameters" in msg
    msg = error_of(write(tmp_path, '[app.params]\nuse_diagonals = 1\n'))
    assert "app.params.use_diagonals must be true or false, got 1" in msg
    msg = error_of(write(tmp_path, '[app.params]\nsteps = 1.5\n'))
    assert "app.params.steps must be an integer, got 1.5" in msg


def test_unknown_app_lists_known(tmp_path):
    msg = error_of(write(tmp_path, '[app]\nname = "rf-polgon"\n'))
    assert "unknown app 'rf-polgon'; known apps: bare, rf-polygon, wander" in msg
    assert "did you mean 'rf-polygon'?" in msg


def test_unknown_builtin_suggests():
    msg = error_of("polgon")
    assert msg.startswith("unknown scenario 'polgon'; built-in scenarios: ")
    assert "polygon" in msg and "did you mean 'polygon'?" in msg


def test_missing_and_invalid_files(tmp_path):
    assert "scenario file not found" in error_of(str(tmp_path / "nope.toml"))
    path = write(tmp_path, "[run\nrobots = 3\n", "broken.toml")
    msg = error_of(path)
    assert msg.startswith(f"{path}: invalid TOML")


# ---------------------------------------------------------------- bad values

@pytest.mark.parametrize("text, expected", [
    ('[run]\nclock = "fast"\n', "run.clock must be one of 'lockstep', 'realtime', got 'fast'"),
    ("[run]\nrobots = 0\n", "run.robots must be an integer in 1..1000, got 0"),
    ("[run]\nrobots = 1001\n", "run.robots must be an integer in 1..1000, got 1001"),
    ("[run]\nseed = -1\n", "run.seed must be an integer >= 0, got -1"),
    ('[run]\nbus = "udp"\n', "run.bus must be one of 'zenoh', 'can', got 'udp'"),
    ("[run]\nduration_s = 0\n", "run.duration_s must be a finite number > 0, got 0"),
    ("[run]\nduration_s = inf\n", "run.duration_s must be a finite number > 0, got inf"),
    ("[run]\nphysics_hz = 95.0\n", "run.physics_hz must be an integer multiple of run.control_hz"),
    ("[run]\nphysics_hz = 5.0\n", "run.physics_hz must be an integer multiple of run.control_hz"),
    ("run = 3\n", "run must be a table, got 3"),
    ("name = 3\n", "name must be a string, got 3"),
    ("[robot]\nencoder_cpr = 20.5\n", "robot.encoder_cpr must be an integer >= 1, got 20.5"),
    ("[robot]\naxle_m = -0.1\n", "robot.axle_m must be a finite number > 0, got -0.1"),
    ("[world]\narena = [1, 0, 0, 1]\n", 'world.arena must be [xmin, ymin, xmax, ymax] with '
                                        'xmin < xmax and ymin < ymax, or "none"'),
    ('[world]\narena = "nothing"\n', "world.arena must be"),
    ('[world]\nobstacles = [{type = "star"}]\n',
     "world.obstacles[0].type must be one of 'circle', 'polygon', got 'star'"),
    ('[world]\nobstacles = [{type = "circle", center = [0, 0]}]\n',
     "world.obstacles[0].radius is required for a circle obstacle"),
    ('[world]\nobstacles = [{type = "circle", center = [0, 0], radius = 0}]\n',
     "world.obstacles[0].radius must be a finite number > 0, got 0"),
    ('[world]\nobstacles = [{type = "polygon", points = [[0, 0], [1, 0]]}]\n',
     "world.obstacles[0].points must be an array of >= 3 points"),
    ('[world]\nobstacles = [{type = "polygon", points = [[0, 0], [1, 1], [2, 2]]}]\n',
     "world.obstacles[0].points must be an array of >= 3 points"),
    ("[world]\nobstacles = [3]\n", "world.obstacles[0] must be a table"),
    ("[world]\nobstacles = [{radius = 1}]\n", "world.obstacles[0].type is required"),
    ('[start]\nmode = "poses"\nposes = [[0, 0, 0]]\n',
     "start.poses must have exactly run.robots = 8 poses, got 1"),
    ("[start]\nposes = [[0, 0, 0]]\n", "start.poses is given but start.mode is 'random'"),
    ('[run]\nrobots = 2\n[start]\nmode = "poses"\nposes = [[0, 0, 0], [0.1, 0, 0]]\n',
     "start.poses[0] and start.poses[1] are closer than 2 * robot.body_radius_m"),
    ('[run]\nrobots = 1\n[start]\nmode = "poses"\nposes = [[9, 0, 0]]\n',
     "start.poses[0] [9.0, 0.0, 0.0] is outside world.arena"),
    ('[run]\nrobots = 1\n[start]\nmode = "poses"\nposes = [[0, 0]]\n',
     "start.poses[0] must be [x, y, theta], got [0, 0]"),
    ("[start]\nmin_separation_m = 0.2\n", "start.min_separation_m must be >= 2 * "
                                          "robot.body_radius_m"),
    ("[run]\nrobots = 200\n", "200 robots 0.6 m apart cannot fit in start.area"),
    ("[start]\narea = [-8, -2, 2, 2]\n", "start.area [-8.0, -2.0, 2.0, 2.0] must lie inside "
                                         "world.arena"),
    ('[start]\nmode = "circle"\nradius_m = 0.3\n', "start.radius_m = 0.3 puts 8 robots closer"),
    ("[sensors.rab]\nrange_noise_m = -0.1\n",
     "sensors.rab.range_noise_m must be a finite number >= 0, got -0.1"),
    ("[sensors.rab]\nocclusion = 1\n", "sensors.rab.occlusion must be true or false, got 1"),
    ("[sensors.proximity]\nbeams = 2.0\n", "sensors.proximity.beams must be an integer in 0..1024"),
    ('[formation]\nshape = "line"\n', "formation.shape must be one of 'polygon', 'points', 'lattice', 'none'"),
    ("[formation]\nedge_m = 0.5\n[app.params]\nedge_m = 0.8\n",
     "app.params.edge_m (0.8) and formation.edge_m (0.5) must agree"),
])
def test_bad_values(tmp_path, text, expected):
    path = write(tmp_path, text)
    msg = error_of(path)
    assert msg.startswith(f"{path}: ") and expected in msg


def test_formation_edge_follows_into_app(tmp_path):
    s = load_scenario(write(tmp_path, "[formation]\nedge_m = 0.7\n"))
    assert s.app.params["edge_m"] == s.formation.edge_m == 0.7
    s = load_scenario(write(tmp_path, "[app.params]\nedge_m = 0.6\n"))
    assert s.app.params["edge_m"] == s.formation.edge_m == 0.6
    s = load_scenario(write(tmp_path, '[formation]\nshape = "none"\n[app.params]\nedge_m = 2\n'))
    assert s.app.params["edge_m"] == 2.0 and s.formation.edge_m == 1.0


def test_shared_edge_length_follows_precedence():
    """polygon.toml sets formation.edge_m = 1.0; the higher layer sets both edge lengths."""
    s = load_scenario("polygon", ["app.params.edge_m=0.8", "formation.edge_m=0.9"])
    assert s.app.params["edge_m"] == s.formation.edge_m == 0.9
    s = load_scenario("polygon", ["formation.edge_m=0.9", "app.params.edge_m=0.8"])
    assert s.app.params["edge_m"] == s.formation.edge_m == 0.8
    s = load_scenario("polygon", ["app.params.edge_m=0.8"], cli={"formation.edge_m": 1.2})
    assert s.app.params["edge_m"] == s.formation.edge_m == 1.2


def test_cli_values_may_be_tuples():
    s = load_scenario("polygon", cli={"world.arena": (-3, -3, 3, 3), "start.area": (-1, -1, 1, 1)})
    assert s.world.arena == (-3.0, -3.0, 3.0, 3.0) and s.start.area == (-1.0, -1.0, 1.0, 1.0)


def test_obstacles_and_poses_become_dataclasses(tmp_path):
    s = load_scenario(write(tmp_path, """
[run]
robots = 2
[world]
obstacles = [{type = "circle", center = [1, 2], radius = 0.5},
             {type = "polygon", points = [[0, 0], [1, 0], [0, 1]]}]
[start]
mode = "poses"
poses = [[0, 0, 0], [1, 0, 3.14]]
"""))
    assert s.world.obstacles == (CircleObstacle(center=(1.0, 2.0), radius=0.5),
                                 PolygonObstacle(points=((0.0, 0.0), (1.0, 0.0), (0.0, 1.0))))
    assert s.start.poses == ((0.0, 0.0, 0.0), (1.0, 0.0, 3.14))
    for o in s.world.obstacles:   # every generic view of an obstacle carries its type
        assert dataclasses.asdict(o)["type"] == vars(o)["type"] == o.to_dict()["type"]
        assert type(o)(**o.to_dict()) == o


# ---------------------------------------------------------------- TOML writer and round trip

RICH = """
name = "rich \\"one\\""
description = "tabs\\tand unicode é"
[run]
robots = 3
physics_hz = 50
control_hz = 12.5
clock = "realtime"
bus = "zenoh"
[robot]
axle_m = 0.3
encoder_cpr = 512
[world]
arena = "none"
obstacles = [{type = "circle", center = [1, 2], radius = 0.1},
             {type = "polygon", points = [[0, 0], [1, 0], [0.5, 0.30000000000000004]], motion = {type = "waypoints", points = [[0, 0, 0], [2, 1, 0.5]], repeat = "loop"}}]
finish_x_m = 4.5
[start]
mode = "poses"
poses = [[0, 0, 0], [1, 0, 0.1], [2, 0, -3.0e-7]]
[sensors.rab]
occlusion = true
range_noise_m = 0.02
[app]
name = "rf-polygon"
params = {gain = 0.1, mode = "angle"}
[formation]
shape = "none"
"""


@pytest.mark.parametrize("text", ["", RICH])
def test_round_trip(tmp_path, text):
    s = load_scenario(write(tmp_path, text))
    again = validate_scenario(tomllib.loads(dump_toml(s.to_dict())))
    assert again == s
    assert again.to_dict() == s.to_dict()


def test_dump_toml_shapes():
    text = dump_toml({"a": 1, "t": {"x": [1.5, [2, 3]], "sub": {"s": "q\"\n"}}, "b": True})
    assert tomllib.loads(text) == {"a": 1, "b": True, "t": {"x": [1.5, [2, 3]],
                                                            "sub": {"s": "q\"\n"}}}
    assert text.index("b = true") < text.index("[t]")   # plain keys before tables
    with pytest.raises(TypeError):
        dump_toml({"a": None})


@given(st.floats(allow_nan=False))
def test_dump_toml_floats_round_trip(x):
    assert tomllib.loads(dump_toml({"x": x}))["x"] == x


@given(st.text())
def test_dump_toml_strings_round_trip(s):
    assert tomllib.loads(dump_toml({s: s}))[s] == s


def test_dump_toml_nan():
    assert math.isnan(tomllib.loads(dump_toml({"x": float("nan")}))["x"])


def test_every_builtin_scenario_loads(monkeypatch):
    """Against the real app registry: a renamed app parameter breaks this, not a user's run."""
    monkeypatch.undo()
    from tools.scenario import builtin_scenarios, load_scenario
    names = builtin_scenarios()
    assert "polygon" in names and "delay-triangle" in names
    for name in names:
        assert load_scenario(name).name == name

