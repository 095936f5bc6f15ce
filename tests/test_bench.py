"""shoal bench's plumbing (its figures are speeds: printed, never asserted)."""
import json
import subprocess
import sys

import numpy as np

from bus.frames import unpack
from tools.bench import _bundle_of, floor_ticks_per_s


def test_floor_bundles_are_well_formed_and_of_the_asked_size():
    for size in (3, 11, 60, 371, 1369):
        b = _bundle_of(size)
        assert abs(len(b) - size) < 3 and unpack(b)


def test_the_floor_runs_over_real_echo_processes():
    assert floor_ticks_per_s(2, 20, 200) > 0


def test_bench_startup_section_prints_json():
    p = subprocess.run([sys.executable, "-m", "tools.cli", "bench", "startup", "--json"], capture_output=True,
                       text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    out = json.loads(p.stdout)
    assert out["startup"]["robot_startup_ms"] > 0 and out["startup"]["robot_rss_mb"] > 0


def test_bench_rejects_an_unknown_section():
    p = subprocess.run([sys.executable, "-m", "tools.cli", "bench", "nope"], capture_output=True, text=True, timeout=60)
    assert p.returncode == 2 and "nope" in p.stderr


def test_a_realtime_run_at_another_robot_count_gets_a_start_at_the_scenarios_density():
    from tools.bench import scaled_start
    from tools.launcher import build_simulator
    from tools.scenario import load_scenario
    assert scaled_start("fish-unification", None) == [] and scaled_start("fish-unification", 120) == []
    assert scaled_start("fish-maintenance", 200) == []          # a random start scales by itself
    sets = scaled_start("fish-unification", 200)
    sc = load_scenario("fish-unification", sets, {"run.robots": 200})
    xy = build_simulator(sc).poses[:, :2]
    assert xy.shape == (200, 2)
    d = np.linalg.norm(xy[:, None] - xy[None], axis=-1) + np.eye(200) * 1e9
    assert d.min() >= sc.start.min_separation_m - 1e-9 and sc.start.min_separation_m >= 0.5


def test_the_free_host_replays_a_scenarios_bundles_to_its_own_robot_processes():
    """Every robot (the real firmware, forked as the launcher forks it) answers every replayed
    tick, or free_host_ticks_per_s raises."""
    from tools.bench import free_host_ticks_per_s
    figure, n = free_host_ticks_per_s("polygon", 2.0, "run.robots=3")
    assert n == 3 and figure > 0
