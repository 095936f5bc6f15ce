"""replay.html of a real run in a real headless browser (Debian's chromium): it loads from
file:// with no error, and screenshots at two times differ where the robots moved.
`shoal view` on a machine without a display prints the page's path."""
from __future__ import annotations

import html
import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
CHROMIUM_FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
                  "--disable-component-update", "--disable-sync", "--no-first-run",
                  "--force-device-scale-factor=1", "--window-size=960,1000", "--virtual-time-budget=5000",
                  "--enable-logging=stderr"]


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("replay") / "run"
    r = subprocess.run([sys.executable, "-m", "tools.cli", "run", "polygon", "--robots", "3", "--duration", "4",
                        "--seed", "2", "--quiet", "--out", str(out)],
                       capture_output=True, text=True, timeout=180, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    return out


def test_replay_is_one_self_contained_file(run_dir):
    page = (run_dir / "replay.html").read_text()
    assert not re.search(r"""(src|href)\s*=\s*["']?(https?:)?//""", page)       # nothing to fetch
    assert "fetch(" not in page and "XMLHttpRequest" not in page
    data = json.loads(html.unescape(re.search(r'<script id="run-data" type="application/json">(.*?)</script>',
                                              page, re.S).group(1)))
    h = data["header"]
    assert h["n"] == 3 and h["frames"] == len(np.load(run_dir / "trajectory.npz")["t"])
    assert h["metric"] == "formation error E_D" and "links" in h["layout"]


def chromium(args, profile: Path) -> subprocess.CompletedProcess:
    return subprocess.run([CHROMIUM, *CHROMIUM_FLAGS, f"--user-data-dir={profile}", *args],
                          capture_output=True, text=True, timeout=120)


def dom_state(url: str, profile: Path, shot: Path) -> tuple[dict, str]:
    """The page's body data attributes and chromium's log, with a screenshot taken as well."""
    r = chromium(["--dump-dom", f"--screenshot={shot}", url], profile)
    body = re.search(r"<body([^>]*)>", r.stdout)
    assert body, r.stderr[-2000:]
    attrs = dict(re.findall(r'data-([a-z-]+)="([^"]*)"', body.group(1)))
    return {k: html.unescape(v) for k, v in attrs.items()}, r.stderr


@pytest.mark.skipif(CHROMIUM is None, reason="Debian's chromium is not installed (apt-get install chromium; "
                                             "make test installs it where apt-get is available)")
def test_replay_in_headless_chromium(run_dir, tmp_path):
    url = (run_dir / "replay.html").resolve().as_uri()
    t_end = float(np.load(run_dir / "trajectory.npz")["t"][-1])
    states, shots = [], []
    for k, t in enumerate((0.0, t_end)):
        shot = tmp_path / f"shot{k}.png"
        state, log = dom_state(f"{url}#t={t}", tmp_path / f"profile{k}", shot)
        assert state.get("ready") == "1" and "error" not in state, (state, log[-2000:])
        assert "Uncaught" not in log, log[-2000:]
        assert shot.exists(), log[-2000:]
        states.append(np.array(json.loads(state["robots-px"])))
        from matplotlib.image import imread
        shots.append(imread(str(shot))[..., :3])
    a, b = shots
    assert a.shape == b.shape
    moved = np.hypot(*(states[1] - states[0]).T) > 10          # robots that moved > 10 px on screen
    assert moved.any(), states
    diff = np.abs(a - b).max(axis=2) > 0.1
    for (x0, y0), (x1, y1) in zip(states[0][moved], states[1][moved]):
        assert diff[y0 - 2:y0 + 3, x0 - 2:x0 + 3].any(), "nothing changed where a robot left"
        assert diff[y1 - 2:y1 + 3, x1 - 2:x1 + 3].any(), "nothing changed where a robot arrived"
    assert diff.mean() < 0.2                                   # the page did not change wholesale


def test_shoal_view_without_a_display_prints_the_path(run_dir):
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    r = subprocess.run([sys.executable, "-m", "tools.cli", "view", str(run_dir)], capture_output=True,
                       text=True, timeout=60, cwd=ROOT, env=env)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == str((run_dir / "replay.html").resolve())
    r = subprocess.run([sys.executable, "-m", "tools.cli", "view", str(run_dir / "nothing")], capture_output=True,
                       text=True, timeout=60, cwd=ROOT, env=env)
    assert r.returncode == 2 and "no replay page" in r.stderr
