"""shoal sweep: grid expansion, value parsing, statistics, plot, and real sweeps of real runs."""
from __future__ import annotations

import csv
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from conftest import descendants, pid_alive, wait_until
from tools import sweep as sw
from tools.scenario import ScenarioError

ROOT = Path(__file__).resolve().parents[1]


def read_csv(path: Path) -> list[dict]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


# --------------------------------------------------------------------------- parsing and grid

def test_split_values_respects_brackets_and_quotes():
    assert sw.split_values("0,100,200") == ["0", "100", "200"]
    assert sw.split_values(" 0.1 , 0.2") == ["0.1", "0.2"]
    assert sw.split_values("[-2, -2, 2, 2],[-3,-3,3,3]") == ["[-2, -2, 2, 2]", "[-3,-3,3,3]"]
    assert sw.split_values('"a,b",c') == ['"a,b"', "c"]
    for bad in ("1,,2", "1,", "[1,2", "1]", '"a'):
        with pytest.raises(ValueError):
            sw.split_values(bad)


def test_param_values_parse_like_set():
    p = sw.parse_param("faults.radio.delay_ms=0,100,200")
    assert p.key == "faults.radio.delay_ms" and p.values == (0, 100, 200)
    assert all(type(v) is int for v in p.values)
    assert sw.parse_param("app.params.avoidance=true,false").values == (True, False)
    assert sw.parse_param("faults.radio.loss=0,0.5").values == (0, 0.5)
    assert sw.parse_param("run.clock=lockstep,realtime").values == ("lockstep", "realtime")
    assert sw.parse_param("start.area=[-2,-2,2,2],[-3,-3,3,3]").values == (
        [-2, -2, 2, 2], [-3, -3, 3, 3])
    for bad in ("faults.radio.loss", "=1,2", "faults.radio.loss=", "x=1,1", "x=1,,2"):
        with pytest.raises(ScenarioError):
            sw.parse_param(bad)


def test_seed_list():
    assert sw.parse_seed_list("3,7,9") == [3, 7, 9]
    for bad in ("3,x", "3,3", "-1"):
        with pytest.raises(ScenarioError):
            sw.parse_seed_list(bad)


def test_grid_is_the_product_first_param_outermost_then_seeds():
    a = sw.parse_param("faults.radio.loss=0,0.5")
    b = sw.parse_param("app.params.avoidance=true,false")
    points, runs = sw.expand_grid([a, b], [3, 7])
    assert [tuple(v for _, _, v in pt.settings) for pt in points] == [
        (0, True), (0, False), (0.5, True), (0.5, False)]
    assert [pt.index for pt in points] == [0, 1, 2, 3]
    assert points[2].sets == ["faults.radio.loss=0.5", "app.params.avoidance=true"]
    assert points[2].name == "p002_loss=0.5_avoidance=true"
    assert len(runs) == 8 and [r.index for r in runs] == list(range(8))
    assert [(r.point.index, r.seed) for r in runs[:4]] == [(0, 3), (0, 7), (1, 3), (1, 7)]
    assert runs[5].name == "p002_loss=0.5_avoidance=true-seed7"
    assert len({r.name for r in runs}) == 8
    # folder-safe names even for array values
    pt = sw.expand_grid([sw.parse_param("start.area=[-2,-2,2,2]")], [1])[0][0]
    assert "/" not in pt.name and " " not in pt.name and "[" not in pt.name


def test_run_command_passes_sets_then_point_values():
    pts, runs = sw.expand_grid([sw.parse_param("faults.radio.loss=0,0.5")], [2])
    cmd = sw.run_command("polygon", runs[1], Path("/tmp/x"), robots=3, duration=3.0,
                         overrides=["sensors.rab.range_noise_m=0.01"])
    assert cmd[:5] == [sys.executable, "-m", "tools.cli", "run", "polygon"]
    assert "--quiet" in cmd and cmd[cmd.index("--seed") + 1] == "2"
    assert cmd[cmd.index("--robots") + 1] == "3" and cmd[cmd.index("--duration") + 1] == "3.0"
    assert cmd[-2:] == ["--set=sensors.rab.range_noise_m=0.01", "--set=faults.radio.loss=0.5"]


# --------------------------------------------------------------------------- statistics

def fake_metrics(fe, conv, sent=100, dropped=10, completed=True):
    return {"completed": completed, "formation_error_final": fe, "convergence_time_s": conv,
            "shape_error_final": fe / 2, "min_pair_distance_m": 0.5, "collisions": 1,
            "links": {"radio": {"sent": sent, "dropped": dropped, "latency_mean_ms": 20.0}}}


def test_metric_values_and_radio_loss_fraction():
    m = fake_metrics(0.1, None, sent=200, dropped=50)
    assert sw.metric_value(m, "radio_loss_fraction") == 0.25
    assert sw.metric_value(m, "radio_latency_mean_ms") == 20.0
    assert sw.metric_value(m, "links.radio.sent") == 200
    assert sw.metric_value(m, "convergence_time_s") is None
    assert sw.metric_value(m, "links.nothing.here") is None
    assert sw.metric_value(fake_metrics(0.1, 1.0, sent=0, dropped=0), "radio_loss_fraction") is None
    assert sw.metric_value({}, "radio_loss_fraction") is None
    sw.check_metric_names(["collisions", "links.radio.latency_p99_ms", "radio_loss_fraction"])
    with pytest.raises(ScenarioError, match="did you mean 'collisions'"):
        sw.check_metric_names(["colisions"])


def test_stats_sample_std_and_nulls():
    s = sw.stats([1.0, 2.0, 3.0, None])
    assert s["mean"] == 2.0 and s["min"] == 1.0 and s["max"] == 3.0
    assert s["std"] == pytest.approx(1.0)                 # sample std (ddof = 1)
    assert sw.stats([4.0]) == {"mean": 4.0, "std": None, "min": 4.0, "max": 4.0}
    assert sw.stats([None, None])["mean"] is None
    assert sw.stats([True, False, True, True])["mean"] == 0.75


def test_summary_converged_fraction_and_failed_runs_left_out():
    a = sw.parse_param("faults.radio.loss=0,0.5")
    points, runs = sw.expand_grid([a], [1, 2, 3, 4])
    R = sw.RunResult
    results = [
        R(runs[0], "ok", 0, fake_metrics(0.1, 10.0)),
        R(runs[1], "ok", 0, fake_metrics(0.2, 20.0)),
        R(runs[2], "robot-failed", 1, fake_metrics(0.3, None)),   # counted, never converged
        R(runs[3], "failed", -9),                                  # no metrics, not counted
        R(runs[4], "ok", 0, fake_metrics(1.0, None, dropped=40)),
        R(runs[5], "interrupted", 130, fake_metrics(5.0, 1.0)),   # partial: not counted
    ]
    names = sw.csv_metrics(["formation_error_final"])
    rows = sw.summarize(points, reversed(results), names)     # finishing order does not matter
    assert [r["point"].index for r in rows] == [0, 1]
    r0, r1 = rows
    assert (r0["runs"], r0["ok_runs"]) == (4, 3)
    assert r0["converged_fraction"] == pytest.approx(2 / 3)
    assert r0["convergence_time_s_mean"] == 15.0 and r0["convergence_time_s_min"] == 10.0
    assert r0["convergence_time_s_std"] == pytest.approx(math.sqrt(50.0))
    assert r0["formation_error_final_mean"] == pytest.approx(0.2)
    assert r0["formation_error_final_max"] == 0.3
    assert r0["radio_loss_fraction_mean"] == pytest.approx(0.1)
    assert (r1["runs"], r1["ok_runs"], r1["converged_fraction"]) == (2, 1, 0.0)
    assert r1["convergence_time_s_mean"] is None and r1["formation_error_final_std"] is None
    assert r1["radio_loss_fraction_mean"] == pytest.approx(0.4)
    assert sw.classify(0, {}) == "ok" and sw.classify(1, {}) == "robot-failed"
    assert sw.classify(0, None) == "failed" and sw.classify(-15, {}) == "failed"
    assert sw.classify(2, {}) == "failed" and sw.classify(130, None) == "interrupted"


def test_csvs_in_grid_order_and_plot_with_two_params(tmp_path):
    a = sw.parse_param("run.clock=lockstep,realtime")          # categorical x axis
    b = sw.parse_param("faults.radio.loss=0,0.2,0.4")
    points, runs = sw.expand_grid([a, b], [1, 2])
    results = [sw.RunResult(r, "ok", 0, fake_metrics(0.1 * r.index, r.seed or None))
               for r in reversed(runs)]
    names = sw.csv_metrics(sw.DEFAULT_PLOT_METRICS)
    sw.write_sweep_csv(tmp_path / "sweep.csv", [a, b], results, names, tmp_path)
    rows = read_csv(tmp_path / "sweep.csv")
    assert [(r["run.clock"], r["faults.radio.loss"], r["seed"]) for r in rows][:3] == [
        ("lockstep", "0", "1"), ("lockstep", "0", "2"), ("lockstep", "0.2", "1")]
    assert rows[0]["completed"] == "true" and rows[0]["radio_loss_fraction"] == "0.1"
    summary = sw.summarize(points, results, names)
    sw.write_summary_csv(tmp_path / "summary.csv", [a, b], summary, names)
    srows = read_csv(tmp_path / "summary.csv")
    assert len(srows) == 6 and srows[0]["converged_fraction"] == "1.0"
    png = sw.plot_sweep(tmp_path / "sweep.png", [a, b], summary, results,
                        list(sw.DEFAULT_PLOT_METRICS), title="t")
    assert png.read_bytes().startswith(b"\x89PNG") and png.stat().st_size > 5000
    text = sw.summary_table([a, b], summary, list(sw.DEFAULT_PLOT_METRICS))
    assert len(text.splitlines()) == 7 and "realtime" in text


def test_default_jobs_is_half_the_cpus(monkeypatch):
    monkeypatch.setattr(os, "cpu_count", lambda: 8)
    assert sw.default_jobs() == 4
    monkeypatch.setattr(os, "cpu_count", lambda: 1)
    assert sw.default_jobs() == 1
    monkeypatch.setattr(os, "cpu_count", lambda: None)
    assert sw.default_jobs() == 1


# --------------------------------------------------------------------------- bad input

def no_popen(*a, **k):
    raise AssertionError("a run was started")


@pytest.mark.parametrize("argv, named", [
    (["--param", "faults.radio.los=0,0.5"], "faults.radio.los"),
    (["--param", "faults.radio.loss=0,0.5", "--param", "app.params.nope=1,2"], "app.params.nope"),
    (["--param", "faults.radio.loss=0,-1"], "faults.radio.loss"),
    (["--param", "run.seed=1,2"], "run.seed"),
    (["--param", "faults.radio.loss=0", "--metrics", "colisions"], "colisions"),
])
def test_bad_param_exits_2_naming_the_key_before_any_run(tmp_path, monkeypatch, capsys, argv, named):
    monkeypatch.setattr(subprocess, "Popen", no_popen)
    out = tmp_path / "sweep"
    rc = sw.main(["polygon", "--robots", "3", "--seeds", "2", "--out", str(out), *argv])
    assert rc == 2
    err = capsys.readouterr().err
    assert named in err and "shoal sweep:" in err
    assert not out.exists()


def test_bad_key_message_suggests_the_right_one(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(subprocess, "Popen", no_popen)
    assert sw.main(["polygon", "--param", "faults.radio.los=0,0.5", "--out", str(tmp_path / "s")]) == 2
    err = capsys.readouterr().err
    assert "(--param faults.radio.los=0)" in err and "did you mean 'faults.radio.loss'" in err


# --------------------------------------------------------------------------- real sweeps

def test_tiny_real_sweep(tmp_path, capsys):
    out = tmp_path / "sweep"
    t0 = time.monotonic()
    rc = sw.main(["polygon", "--robots", "3", "--duration", "3", "--param",
                  "faults.radio.loss=0,0.5", "--seeds", "2", "--jobs", "2", "--out", str(out)])
    wall = time.monotonic() - t0
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    rows = read_csv(out / "sweep.csv")
    assert [(r["faults.radio.loss"], r["seed"]) for r in rows] == [
        ("0", "1"), ("0", "2"), ("0.5", "1"), ("0.5", "2")]
    assert all(r["status"] == "ok" and r["exit_code"] == "0" and r["completed"] == "true"
               for r in rows)
    for r in rows:
        assert (out / r["run_dir"] / "metrics.json").is_file()
        loss = float(r["radio_loss_fraction"])
        if r["faults.radio.loss"] == "0":
            assert loss == 0.0
        else:
            assert 0.3 <= loss <= 0.7, loss
        assert float(r["formation_error_final"]) >= 0.0
    summary = read_csv(out / "summary.csv")
    assert [s["faults.radio.loss"] for s in summary] == ["0", "0.5"]
    assert all(s["runs"] == "2" and s["ok_runs"] == "2" for s in summary)
    assert "converged_fraction" in summary[0] and "formation_error_final_std" in summary[0]
    assert (out / "sweep.png").stat().st_size > 5000
    assert str(out / "sweep.csv") in captured.out and "ok/runs" in captured.out
    print(f"tiny sweep wall time {wall:.1f} s")


def test_ctrl_c_stops_runs_leaves_no_process_and_writes_the_csv(tmp_path):
    out = tmp_path / "sweep"
    # realtime runs of 60 s: certainly still running when interrupted
    proc = subprocess.Popen([sys.executable, "-m", "tools.sweep", "polygon", "--robots", "2",
                             "--set", "run.clock=realtime", "--duration", "60", "--param",
                             "faults.radio.loss=0,0.5", "--seeds", "2", "--jobs", "2",
                             "--out", str(out)], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        started = lambda: len(list(out.glob("runs/*/logs/robot_1.log"))) == 2   # noqa: E731
        assert wait_until(started, 30.0), "the runs did not start"
        time.sleep(0.5)
        tree = descendants(proc.pid)
        assert len(tree) >= 2 * 3          # two launchers, each with two robots
        proc.send_signal(signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 130, stderr
    assert wait_until(lambda: not any(pid_alive(p) for p in tree), 5.0)
    rows = read_csv(out / "sweep.csv")
    assert [(r["faults.radio.loss"], r["seed"], r["status"]) for r in rows] == [
        ("0", "1", "interrupted"), ("0", "2", "interrupted")]
    assert all(r["exit_code"] == "130" for r in rows)
    assert "interrupted" in stderr and str(out / "sweep.csv") in stdout
