"""shoal bench's plumbing (its figures are speeds: printed, never asserted)."""
import json
import subprocess
import sys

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
