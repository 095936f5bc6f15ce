"""tools.fuzz's configuration targets (scenario, scenario-text, set): validate_scenario and
load_scenario of mutated TOML trees and text, parse_set of random ``--set`` overrides."""
from __future__ import annotations

import random
import tomllib

from .fuzz_core import Outcome, _bug, mutate_bytes

# ------------------------------------------------------------------------------ scenarios and --set

_LEAVES = (0, 1, -1, 2, 0.5, -0.5, 1e9, -1e9, 1e308, float("inf"), float("-inf"), float("nan"), True, False,
           "", "none", "circle", "polygon", "random", "poses", "grid", "lockstep", "realtime", "can", "zenoh",
           "vector", "x" * 50, [], [0], [0, 0], [0, 0, 0], [1, 2, 3, 4], [-1, -1, 1, 1], [[0, 0], [1, 0], [0, 1]],
           [[0, 0, 0]], ["a"], [True], {}, {"type": "circle"}, {"type": "circle", "center": [0, 0], "radius": 1},
           {"kind": "rab", "at_s": 1.0, "mode": "blind", "sector_rad": [0, 1]}, {"type": "waypoints", "points": [[0, 0, 0]]})
_NEW_KEYS = ("robots", "seed", "x", "mode", "type", "params", "motion", "kind", "at_s", "range_m", "edge_m",
             "name", "poses", "center", "area", "interface", "events", "radio", "app", "robtos")


def _mutate_tree(rng: random.Random, tree, depth: int = 0):
    """A copy of a TOML tree with a few changes: a leaf replaced, a key dropped or added, a table
    or array swapped for a leaf."""
    if isinstance(tree, dict):
        out = dict(tree)
        if out and rng.random() < 0.7:
            k = rng.choice(list(out))
            r = rng.random()
            if r < 0.15:
                del out[k]
            elif r < 0.25:
                out[k] = rng.choice(_LEAVES)
            else:
                out[k] = _mutate_tree(rng, out[k], depth + 1)
        if rng.random() < 0.1:
            out[rng.choice(_NEW_KEYS)] = rng.choice(_LEAVES)
        return out
    if isinstance(tree, list):
        out = list(tree)
        if out and rng.random() < 0.7:
            i = rng.randrange(len(out))
            out[i] = _mutate_tree(rng, out[i], depth + 1)
        elif rng.random() < 0.3:
            out.append(rng.choice(_LEAVES))
        elif out:
            del out[rng.randrange(len(out))]
        return out
    if rng.random() < 0.5 and isinstance(tree, (int, float)) and not isinstance(tree, bool):
        return rng.choice((tree * -1, tree * 1000, tree + 1, 0, tree / 3 if tree else 1e-9))
    return rng.choice(_LEAVES)


def _scenario_trees() -> list[dict]:
    from tools.scenario import BUILTIN_DIR, builtin_scenarios
    return [tomllib.loads((BUILTIN_DIR / f"{name}.toml").read_text()) for name in builtin_scenarios()]


def target_scenario(rng: random.Random, n: int, out: Outcome, keep_going: bool) -> None:
    from tools.scenario import ScenarioError, validate_scenario
    trees = _scenario_trees()
    accepted = 0
    for k in range(n):
        tree = rng.choice(trees)
        for _ in range(rng.choice((1, 1, 2, 3, 6))):
            tree = _mutate_tree(rng, tree)
        out.inputs += 1
        try:
            sc = validate_scenario(tree, label="fuzz.toml")
            accepted += 1
            if k % 20 == 0:                                # its resolved TOML loads back the same
                again = validate_scenario(tomllib.loads(sc.to_toml()), label="fuzz.toml")
                if again != sc:
                    raise AssertionError("a scenario's resolved TOML loads back different")
        except ScenarioError:
            out.rejected += 1
        except Exception as exc:  # noqa: BLE001
            _bug(out, exc, tree, keep_going)
    out.counters["accepted"] = accepted


def _set_text(rng: random.Random) -> str:
    from tools.scenario import _value as toml_value
    keys = ("run.robots", "run.clock", "run.duration_s", "app.params.heading_mode", "app.params.edge_m",
            "app.params.avoidance", "app.params.nosuch", "app.name", "faults.radio.loss", "faults.events",
            "start.mode", "start.area", "world.arena", "world.obstacles", "sensors.rab.range_m", "can.interface",
            "formation.shape", "run", "run.robots.x", "a..b", "", ".", "app.params", "robot.axle_m")
    if rng.random() < 0.3:                      # a good override, perhaps with a value at an edge
        return rng.choice(("run.robots=3", "run.robots=1000", "run.clock=realtime", "run.duration_s=0.1",
                           "app.params.avoidance=false", "faults.radio.loss=1", "faults.radio.loss=0.0",
                           "sensors.rab.range_m=1e-9", "world.arena=\"none\"", "start.mode=\"circle\"",
                           "run.seed=0", "run.bus=can", "can.interface=socketcand", "formation.shape=\"none\"",
                           "robot.axle_m=0.5", "app.params.edge_m=1e6", "app.params.leader_id=2"))
    key = rng.choice(keys)
    r = rng.random()
    if r < 0.5:
        value = toml_value(rng.choice(_LEAVES))
    elif r < 0.8:
        value = rng.choice(("realtime", "vectr", "[1,", "{a=1}", "'x'", '"x"', "1e999", "nan", "0x10", "true",
                            "[[1,2],[3,4]]", "1,2", "=", "\\", '"\\u0000"'))
    else:
        value = "".join(chr(rng.choice((rng.randrange(32, 127), rng.randrange(0, 0x3000)))) for _ in range(rng.randint(0, 12)))
    sep = rng.choice(("=", "=", "=", " = ", "", "=="))
    text = f"{key}{sep}{value}"
    return mutate_bytes(rng, text.encode(), 200).decode("utf-8", "replace") if rng.random() < 0.2 else text


def target_set(rng: random.Random, n: int, out: Outcome, keep_going: bool) -> None:
    from tools.scenario import ScenarioError, load_scenario, parse_set
    for k in range(n):
        texts = [_set_text(rng) for _ in range(rng.choice((1, 1, 2, 3)))]
        out.inputs += 1
        try:
            for t in texts:
                try:
                    parse_set(t)
                except ScenarioError:
                    pass
            load_scenario(rng.choice(("polygon", "lft-figure-eight", "fish-passage")), texts)
        except ScenarioError:
            out.rejected += 1
        except Exception as exc:  # noqa: BLE001
            _bug(out, exc, texts, keep_going)


def target_scenario_text(rng: random.Random, n: int, out: Outcome, keep_going: bool) -> None:
    """TOML text mutated at the byte level, through the file loader (tomllib and validation)."""
    import tempfile
    from pathlib import Path

    from tools.scenario import BUILTIN_DIR, ScenarioError, builtin_scenarios, load_scenario
    texts = [(BUILTIN_DIR / f"{s}.toml").read_bytes() for s in builtin_scenarios()]
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "fuzz.toml"
        for _ in range(n):
            data = mutate_bytes(rng, rng.choice(texts), 1 << 16)
            path.write_bytes(data)
            out.inputs += 1
            try:
                load_scenario(str(path))
            except ScenarioError:
                out.rejected += 1
            except Exception as exc:  # noqa: BLE001
                _bug(out, exc, data[:200], keep_going)
