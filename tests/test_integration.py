"""End to end: real robot processes, a real zenoh router, the host simulator, in lockstep and
real time. Robots' processes and the bus are real; nothing here is mocked."""
import json
import math
import os
import signal
import subprocess
import sys

import numpy as np
import pytest

from conftest import descendants, pid_alive, robots_of, wait_until


def reached(m):
    return m["formation_error_final"] < 0.05 and m["shape_error_final"] < 0.05


@pytest.mark.parametrize("n,bus", [(4, "zenoh"), (8, "zenoh"), (4, "can")])
def test_lockstep_robots_reach_the_polygon(run, n, bus):
    out = run("polygon", robots=n, duration_s=60.0 if bus == "zenoh" else 30.0, bus=bus)
    m = out.metrics
    assert m["completed"] and m["robots_joined"] == n and not out.failed
    assert reached(m), m
    assert m["collisions"] == 0 and m["min_pair_distance_m"] > 0.36
    assert m["deadline_misses"] == 0
    assert m["convergence_time_s"] is not None and m["convergence_time_s"] < 25.0
    for f in ("metrics.json", "trajectory.csv", "trajectory.npz", "plot.png", "scenario.toml"):
        assert (out.out_dir / f).stat().st_size > 0
    # every robot stopped on its own at the end of the run (not killed by the launcher)
    for r in out.robots:
        assert r.returncode == 0
        assert "stopped (end of run)" in r.log_path.read_text()


def test_same_seed_same_trajectory_other_seed_differs(run):
    a = run("polygon", robots=5, duration_s=8.0, seed=7).metrics
    b = run("polygon", robots=5, duration_s=8.0, seed=7).metrics
    c = run("polygon", robots=5, duration_s=8.0, seed=8).metrics
    assert a["trajectory_sha256"] == b["trajectory_sha256"]
    assert a["trajectory_sha256"] != c["trajectory_sha256"]


@pytest.mark.parametrize("n", [3, 12])
def test_lockstep_small_and_large_swarms_run(run, n):
    m = run("polygon", robots=n, duration_s=5.0, seed=3).metrics
    assert m["completed"] and m["robots_joined"] == n and m["deadline_misses"] == 0
    assert m["radio_broadcasts"] == 50 * n          # one radio broadcast per robot per tick


@pytest.mark.parametrize("bus", ["zenoh", "can"])
def test_short_realtime_run(run, bus):
    out = run("polygon", robots=4, duration_s=3.0, clock="realtime", bus=bus)
    m = out.metrics
    assert m["completed"] and not out.failed
    assert 2.5 < m["wall_s"] < 6.0                  # real time: as long as simulated (generous on a loaded box)
    # each robot ran its own loop at about 10 Hz on its own clock
    for r in out.robots:
        line = [l for l in r.log_path.read_text().splitlines() if "stopped" in l][0]
        ticks = int(line.split("ticks=")[1].split()[0])
        assert 20 <= ticks <= 40, line


def shoal(*args):
    return [sys.executable, "-m", "tools.cli", *args]


def test_bad_scenario_key_fails_before_any_process(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('[run]\nrobtos = 4\n')
    p = subprocess.run(shoal("run", str(bad), "--out", str(tmp_path / "o")), capture_output=True, text=True, timeout=60)
    assert p.returncode == 2
    assert "robtos" in p.stderr and "bad.toml" in p.stderr and "run.robots" in p.stderr
    assert not (tmp_path / "o").exists()


def test_killing_the_launcher_leaves_no_process(tmp_path):
    p = subprocess.Popen(shoal("run", "polygon", "--duration", "600", "--clock", "realtime", "--quiet",
                               "--out", str(tmp_path / "o")), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        assert wait_until(lambda: len(robots_of(p.pid)) == 8, 60), "robots never started"
        kids = descendants(p.pid)                                 # the robots and their spawner
        p.send_signal(signal.SIGKILL)
        p.wait()
        assert wait_until(lambda: not any(pid_alive(k) for k in kids), 10.0), "robots outlived the launcher"
    finally:
        p.kill()


def test_ctrl_c_keeps_results_and_reports_a_dead_robot(tmp_path):
    import threading
    out = tmp_path / "o"
    p = subprocess.Popen(shoal("run", "polygon", "--duration", "3600", "--quiet", "--out", str(out)),
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    lines = []
    reader = threading.Thread(target=lambda: lines.extend(iter(p.stderr.readline, "")), daemon=True)
    reader.start()
    try:
        assert wait_until(lambda: len(robots_of(p.pid)) == 8, 60)
        victim = robots_of(p.pid)[3]
        assert wait_until(lambda: any("8 of 8 robots joined" in l for l in lines), 60), lines
        os.kill(victim, signal.SIGKILL)
        assert wait_until(lambda: any("robot 3 lost" in l for l in lines), 20), lines
        kids = descendants(p.pid)
        p.send_signal(signal.SIGINT)
        p.wait(30)
        reader.join(5)
        stderr = "".join(lines)
    finally:
        p.kill()
    assert p.returncode == 130
    assert "robot 3 exited with status -9" in stderr
    m = json.loads((out / "metrics.json").read_text())
    assert m["interrupted"] and [d["robot"] for d in m["robots_died"]] == [3]
    assert (out / "trajectory.csv").stat().st_size > 0 and (out / "plot.png").exists()
    assert not any(pid_alive(k) for k in kids)


@pytest.mark.slow
def test_hung_robot_misses_deadlines_then_is_dropped(tmp_path):
    """SIGSTOP one robot in lockstep: the host counts its deadline misses, keeps the others
    running, and drops it when its zenoh lease (1 s) expires."""
    import threading
    out = tmp_path / "o"
    p = subprocess.Popen(shoal("run", "polygon", "--duration", "3600", "--quiet", "--out", str(out),
                               "--set", "run.deadline_s=0.2"),
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    lines = []
    reader = threading.Thread(target=lambda: lines.extend(iter(p.stderr.readline, "")), daemon=True)
    reader.start()
    victim = None
    try:
        assert wait_until(lambda: len(robots_of(p.pid)) == 8, 60)
        victim = robots_of(p.pid)[2]
        assert wait_until(lambda: any("8 of 8 robots joined" in l for l in lines), 60), lines
        os.kill(victim, signal.SIGSTOP)
        assert wait_until(lambda: any("robot 2 lost" in l for l in lines), 20), lines
        p.send_signal(signal.SIGINT)
        p.wait(30)
    finally:
        if victim and pid_alive(victim):
            os.kill(victim, signal.SIGCONT)
        p.kill()
    m = json.loads((out / "metrics.json").read_text())
    assert m["deadline_misses_by_robot"][2] >= 1
    assert sum(m["deadline_misses_by_robot"]) == m["deadline_misses_by_robot"][2]
    assert [d["robot"] for d in m["robots_died"]] == [2]


def test_impaired_radio_is_measured_and_deterministic(run):
    sets = ("faults.radio.delay_ms=300", "faults.radio.loss=0.3")
    a = run("polygon", *sets, robots=5, duration_s=10.0, seed=4).metrics
    b = run("polygon", *sets, robots=5, duration_s=10.0, seed=4).metrics
    radio = a["links"]["radio"]
    assert radio["sent"] == 5 * 4 * 100                       # every copy between robots in range
    assert abs(radio["dropped"] / radio["sent"] - 0.3) < 0.05  # 2000 copies: sigma about 0.01
    assert radio["latency_mean_ms"] == pytest.approx(300.0)
    assert radio["dropped_by_cause"] == {"random": radio["dropped"]}
    assert a["trajectory_sha256"] == b["trajectory_sha256"] and a["links"] == b["links"]


def test_cli_radio_flags_reach_the_scenario(tmp_path):
    p = subprocess.run(shoal("run", "polygon", "--robots", "3", "--duration", "2", "--quiet", "--delay", "0.2s",
                             "--jitter", "20ms", "--loss", "0.1", "--burst", "0.05,0.25", "--out", str(tmp_path / "o")),
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    text = (tmp_path / "o" / "scenario.toml").read_text()
    for line in ("delay_ms = 200.0", "jitter_ms = 20.0", "loss = 0.1", "ge_p = 0.05", "ge_r = 0.25"):
        assert line in text


def test_formation_degrades_gracefully_under_heavy_faults(run):
    """Heavy radio loss and delay, a slow motor link, lossy sensors, a stuck wheel and a
    blackout: the run completes with every robot alive; nothing crashes."""
    out = run("polygon", "faults.radio.loss=0.5", "faults.radio.delay_ms=500", "faults.motor.delay_ms=100",
              "faults.sensor.loss=0.2",
              "faults.events=[{kind='motor', at_s=2.0, until_s=6.0, robots=[1], mode='stuck'}, "
              "{kind='blackout', at_s=3.0, until_s=5.0, robots=[2]}]",
              robots=6, duration_s=10.0)
    m = out.metrics
    assert m["completed"] and not out.failed and not m["robots_died"] and m["deadline_misses"] == 0
    assert m["formation_error_final"] is not None and math.isfinite(m["formation_error_final"])
    assert m["links"]["radio"]["dropped_by_cause"].get("partition", 0) > 0
    assert m["links"]["motor"]["latency_mean_ms"] == pytest.approx(100.0)
    events = [json.loads(l) for l in (out.out_dir / "events.jsonl").read_text().splitlines()]
    assert [(e["event"], e["kind"]) for e in events] == [("start", "motor"), ("scheduled", "blackout"), ("end", "motor")]


def test_external_robot_joins_and_the_run_proceeds(tmp_path):
    """--external 1: the launcher prints the firmware command and waits; we start it by hand."""
    import shlex
    import threading
    out = tmp_path / "o"
    p = subprocess.Popen(shoal("run", "polygon", "--robots", "3", "--duration", "3", "--quiet", "--external", "1",
                               "--out", str(out)), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    lines = []
    reader = threading.Thread(target=lambda: lines.extend(iter(p.stderr.readline, "")), daemon=True)
    reader.start()
    ext = None
    try:
        assert wait_until(lambda: any("-m firmware_py" in l for l in lines), 60), lines
        cmd = shlex.split([l for l in lines if "-m firmware_py" in l][0])
        assert "--die-with-parent" not in cmd and cmd[cmd.index("--robot-id") + 1] == "1"
        assert wait_until(lambda: sorted(robots_of(p.pid)) == [0, 2], 30)   # robots 0 and 2 only
        ext = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        p.wait(60)
        ext_out, _ = ext.communicate(timeout=10)
    finally:
        p.kill()
        if ext:
            ext.kill()
    assert p.returncode == 0, "".join(lines)
    m = json.loads((out / "metrics.json").read_text())
    assert m["robots_joined"] == 3 and m["completed"] and m["deadline_misses"] == 0
    assert ext.returncode == 0 and "stopped (end of run)" in ext_out


def test_fish_school_runs_anonymous_over_the_real_stack(run):
    """A small school through real processes: anonymous readings, goal beacon, lattice metrics."""
    out = run("fish-maintenance", "start.area=[-0.5, -1.0, 2.5, 2.0]", robots=10, duration_s=20.0)
    m = out.metrics
    assert m["completed"] and not out.failed and m["deadline_misses"] == 0
    assert m["lattice_quality_final"] is not None and m["groups_final"] >= 1
    assert m["radio_broadcasts"] == 0                    # seed 004: no communication at all
    t = out.result.t
    x0, x1 = out.result.poses[0, :, 0].mean(), out.result.poses[-1, :, 0].mean()
    assert x1 - x0 > 2.0                                  # the school moved toward the goal at x = 12 m


@pytest.mark.parametrize("name,within_s,closest_m", [("flores-four", 40.0, 0.42), ("ap-polygon", 40.0, 0.37)])
def test_pose_based_formations_over_the_real_stack(run, name, within_s, closest_m):
    """seed 002 (own pose + neighbours' poses over the radio) and seed 000's AP algorithm; bodies
    touch at 0.36 m, flores' avoidance keeps its robots' centres farther apart."""
    m = run(name, duration_s=within_s).metrics
    assert m["completed"] and m["deadline_misses"] == 0 and m["collisions"] == 0
    assert m["min_pair_distance_m"] > closest_m
    assert m["formation_error_final"] < 0.05 and m["shape_error_final"] < 0.05, m
    assert m["radio_broadcasts"] > 0 and m["links"]["radio"]["delivered"] > 0


def test_ap_polygon_survives_radio_delay(run):
    """AP depends on positions over the radio: 0.5 s delay slows it but it still converges."""
    m = run("ap-polygon", "faults.radio.delay_ms=500", duration_s=60.0).metrics
    assert m["formation_error_final"] < 0.05 and m["shape_error_final"] < 0.05
    assert m["links"]["radio"]["latency_mean_ms"] == pytest.approx(500.0)


def test_lft_passes_a_narrow_passage_over_the_real_stack(run):
    """seed 001: the triangle transforms into a column through a passage narrower than itself."""
    out = run("lft-obstacles")
    m = out.metrics
    assert m["completed"] and m["collisions"] == 0 and m["deadline_misses"] == 0
    assert m["formation_error_final"] < 0.05 and m["shape_error_final"] < 0.05   # back in the triangle
    x = out.result.poses[-1, :, 0]
    assert (x > 6.5).all()                                                       # all three went through
    assert m["formation_error_mean"] > 0.1                                       # ... by changing shape
    assert 0.0 < m["obstacle_density_mean"] < 1.0          # the followers' eta, published as telemetry
    assert (out.out_dir / "telemetry.csv").read_text().startswith("t_s,robot,eta")
    # the series behind the figures, one row per tick
    cols = (out.out_dir / "series.csv").read_text().splitlines()[0].split(",")
    assert cols == ["t_s", "formation_error", "energy_m2", "orientation_error", "obstacle_density"]
    ser = np.genfromtxt(out.out_dir / "series.csv", delimiter=",", skip_header=1)
    assert ser[:, 0].tolist() == out.result.t.tolist()
    assert np.mean(ser[:, 3]) == pytest.approx(m["orientation_error_mean"])
    assert np.nanmean(ser[:, 4]) == pytest.approx(m["obstacle_density_mean"], rel=1e-9)


def test_observer_followers_track_the_leader_over_the_real_stack(run):
    m = run("observer-leader").metrics                     # 80 s: once round the 8 m x 5 m loop
    assert m["completed"] and m["collisions"] == 0 and m["deadline_misses"] == 0
    assert m["formation_error_final"] < 0.1
    # the followers' estimates of the leader's position (their telemetry) against the truth
    assert m["estimation_error_final"] is not None and m["estimation_error_final"] < 0.1


def test_lft_patrols_through_two_rooms(run):
    m = run("lft-rooms").metrics
    assert m["completed"] and m["collisions"] == 0
    assert m["formation_error_final"] < 0.05 and m["formation_error_mean"] > 0.1


def test_lft_followers_keep_up_with_a_figure_eight(run):
    """seed 001 S1-I: followers hold the triangle within a bound while the leader drives a
    figure eight at 0.5 m/s (seed: mean E_D 0.27; ours 0.36 on the full stack, see fidelity.md)."""
    m = run("lft-figure-eight").metrics
    assert m["completed"] and m["collisions"] == 0 and m["min_pair_distance_m"] > 0.5
    assert m["formation_error_mean"] < 0.5 and m["orientation_error_mean"] < 0.5


@pytest.mark.parametrize("name, eta_min", [("lft-outer-posts", 0.03), ("lft-inner-loop", 0.1)])
def test_lft_figure_eight_among_static_obstacles(run, name, eta_min):
    """seed 001 S1-II A (posts at the outer edges) and B (obstacles inside the loops): the
    followers sense them (eta), keep clear and stay in formation within a bound."""
    m = run(name).metrics
    assert m["completed"] and m["collisions"] == 0 and m["min_pair_distance_m"] > 0.5
    assert m["obstacle_density_mean"] > eta_min
    assert m["formation_error_mean"] < 0.55 and m["formation_error_final"] < 0.5


def test_lft_leader_gives_way_to_a_person_crossing(run):
    """seed 001 S1-III: a 0.25 m disc walks across the leader's path at 0.8 m/s; the robots see
    it only with their rings, brake and pass behind it without touching it."""
    out = run("lft-crossing", duration_s=12.0)
    m = out.metrics
    assert m["completed"] and m["collisions"] == 0
    track = np.loadtxt(out.out_dir / "obstacles.csv", delimiter=",", skiprows=1)   # t, k, dx, dy
    t, poses = out.result.t, out.result.poses
    assert track[:, 0].tolist() == t.tolist() and np.ptp(track[:, 3]) > 8.0          # it walked
    person = np.array([1.5, 4.0]) + track[:, 2:4]
    gap = np.hypot(*(poses[:, :, :2] - person[:, None, :]).transpose(2, 0, 1)) - 0.25 - 0.18
    assert gap.min() > 0.05
    v = np.hypot(*np.diff(poses[:, 0, :2], axis=0).T) / np.diff(t)
    assert v[(t[1:] > 2.5) & (t[1:] < 5.0)].min() < 0.3 < v[(t[1:] > 7.0)].min()   # slowed, then on


@pytest.mark.slow
def test_seed000_formations_travel_to_a_target_between_posts(run):
    """S0-C: both of seed 000's algorithms take the target from goal beacon 0 and carry the
    octagon down a corridor of posts slightly narrower than itself; AP, which knows the
    positions, deforms less (the seed: "AP holds formation better")."""
    peak = {}
    for app in ("ap-polygon", "rf-polygon"):
        out = run("ap-vs-rf", f'app.name="{app}"', duration_s=60.0)
        m, poses = out.metrics, out.result.poses
        assert m["completed"] and m["collisions"] == 0 and m["deadline_misses"] == 0
        assert poses[-1, :, 0].mean() - poses[0, :, 0].mean() > 4.5      # toward the target at x = 12
        assert m["formation_error_mean"] < 0.05
        energy = np.loadtxt(out.out_dir / "energy.csv", delimiter=",", skiprows=1)
        assert energy.shape == (len(out.result.t), 2)
        peak[app] = energy[:, 1].max()
    assert peak["ap-polygon"] < 0.5 * peak["rf-polygon"] < 0.5, peak


def test_seed000_among_randomly_moving_posts_is_reproducible(run):
    """S0-D: posts on the way move up and down at random (seeded per obstacle); the formation
    still advances, and the same seed gives the same trajectory and the same post paths."""
    a = run("ap-vs-rf-moving", duration_s=30.0)
    b = run("ap-vs-rf-moving", duration_s=30.0)
    assert a.metrics["completed"] and a.metrics["collisions_robot_robot"] == 0
    assert a.metrics["trajectory_sha256"] == b.metrics["trajectory_sha256"]
    ta = (a.out_dir / "obstacles.csv").read_text()
    assert ta == (b.out_dir / "obstacles.csv").read_text()
    track = np.loadtxt(a.out_dir / "obstacles.csv", delimiter=",", skiprows=1).reshape(-1, 8, 4)
    assert (np.ptp(track[:, :, 3], axis=0) > 0.5).all() and not track[:, :, 2].any()   # vertical only
    poses = a.result.poses
    assert poses[-1, :, 0].mean() - poses[0, :, 0].mean() > 2.0


def test_shoal_list_names_every_builtin_with_its_description(capsys):
    from tools.cli import main
    from tools.scenario import builtin_scenarios, load_scenario
    assert main(["list"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert [ln.split()[0] for ln in lines] == builtin_scenarios()
    for ln in lines:
        sc = load_scenario(ln.split()[0])
        assert ln.endswith(sc.description) and f"{sc.run.robots} robots" in ln and sc.app.name in ln


def test_robot_started_after_its_launcher_died_exits():
    """PR_SET_PDEATHSIG only covers a parent alive when it is set: a robot whose launcher died
    while it was starting (its parent is no longer the pid it was given) exits at once."""
    from tools.launcher import firmware_command
    from tools.scenario import load_scenario
    cmd = firmware_command(load_scenario("polygon"), 0, "x", "tcp/127.0.0.1:9")
    flag = [a for a in cmd if a.startswith("--die-with-parent=")]
    assert flag == [f"--die-with-parent={os.getpid()}"]
    cmd[cmd.index(flag[0])] = "--die-with-parent=1"          # pid 1 is not this robot's parent
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
    assert p.returncode == 1 and "launcher 1 died before this robot started" in p.stderr


def test_readme_scenario_example_is_a_valid_scenario(tmp_path):
    """The README's scenario-format block is kept true: it loads, with every key it shows."""
    import re
    from pathlib import Path
    from tools.scenario import load_scenario
    text = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    block = re.search(r"```toml\n(.*?)```", text, re.S).group(1)
    (tmp_path / "readme.toml").write_text(block)
    sc = load_scenario(str(tmp_path / "readme.toml"))
    assert sc.world.obstacles[-1].motion["type"] == "waypoints" and sc.world.finish_x_m == 6.4
    assert sc.faults.events and sc.app.name == "rf-polygon"


def test_firmware_geometry_carries_the_robots_motor_constants():
    import json as _json
    from tools.launcher import firmware_command
    from tools.scenario import load_scenario
    sc = load_scenario("lft-obstacles", ["robot.motor_time_constant_s=0.08", "robot.max_wheel_accel_rad_s2=12.0"])
    cmd = firmware_command(sc, 0, "x", "tcp/127.0.0.1:9")
    geo = _json.loads(cmd[cmd.index("--geometry") + 1])
    assert geo["motor_time_constant_s"] == 0.08 and geo["max_wheel_accel_rad_s2"] == 12.0
    from firmware_py.app import Geometry, get_app
    app = get_app("lft")(1, 3, dict(sc.app.params), Geometry(**geo), __import__("random").Random(0))
    assert app._wacc == 12.0
