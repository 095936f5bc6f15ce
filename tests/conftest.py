import os
import subprocess
import time
from pathlib import Path

import pytest

from tools.scenario import load_scenario


def pytest_configure(config):
    os.environ.setdefault("MPLBACKEND", "Agg")


@pytest.fixture
def run(tmp_path):
    """Run a scenario in-process (real robot processes over real zenoh) and return its outcome."""
    from tools.launcher import run_scenario

    def _run(name="polygon", *sets, out=None, **cli):
        sc = load_scenario(name, list(sets), {f"run.{k}": v for k, v in cli.items()})
        return run_scenario(sc, Path(out or tmp_path / f"run{len(list(tmp_path.iterdir()))}"))
    return _run


def children_of(pid: int) -> list[int]:
    out = subprocess.run(["pgrep", "-P", str(pid)], capture_output=True, text=True).stdout
    return [int(x) for x in out.split()]


def descendants(pid: int) -> list[int]:
    """Every process below ``pid``: a launcher's robots are children of its robot spawner."""
    todo, seen = [pid], []
    while todo:
        for c in children_of(todo.pop()):
            seen.append(c)
            todo.append(c)
    return seen


def robots_of(launcher_pid: int) -> dict[int, int]:
    """{robot id: pid} of a launcher's robot processes (their kernel name is robotK)."""
    out = {}
    for pid in descendants(launcher_pid):
        try:
            comm = open(f"/proc/{pid}/comm").read().strip()
        except OSError:
            continue
        if comm.startswith("robot") and comm[5:].isdigit():
            out[int(comm[5:])] = pid
    return out


def pid_alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(") ")[-1].split()[0] != "Z"
    except FileNotFoundError:
        return False


def wait_until(pred, timeout: float) -> bool:
    """Poll ``pred`` (a real-process condition, not a sleep standing in for sim time)."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.05)
    return pred()
