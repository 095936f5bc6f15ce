"""The results folder of a run: resolved scenario, trajectories, metrics, plot, summary."""
from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np

from firmware_py.formation import polygon_desired_distance, polygon_edges, polygon_positions

from . import metrics as mt
from .scenario import Scenario, dump_toml


def write_scenario(out_dir: Path, sc: Scenario) -> None:
    (out_dir / "scenario.toml").write_text(dump_toml(sc.to_dict()))


def formation_of(sc: Scenario):
    """(edges, desired distances (E,), desired shape (N, 2), edge length) or None."""
    n, f = sc.run.robots, sc.formation
    if n < 2:
        return None
    if f.shape == "polygon":
        edges = polygon_edges(n)
        desired = np.array([polygon_desired_distance(n, f.edge_m, i, j) for i, j in edges])
        return edges, desired, np.array(polygon_positions(n, f.edge_m)), f.edge_m
    if f.shape == "points":
        shape = np.array(f.points, dtype=float)
        edges = list(f.edges) or [(i, j) for i in range(n) for j in range(i + 1, n)]
        desired = np.array([np.hypot(*(shape[j] - shape[i])) for i, j in edges])
        return edges, desired, shape, f.edge_m
    return None


def measured_points(sc: Scenario, poses: np.ndarray) -> np.ndarray:
    """The poses whose positions the formation metrics measure: the centres, or the point
    ``formation.offset_m`` ahead of each (seed 002 controls its off-axis point)."""
    ell = sc.formation.offset_m
    if not ell:
        return poses
    out = poses.copy()
    out[..., 0] += ell * np.cos(poses[..., 2])
    out[..., 1] += ell * np.sin(poses[..., 2])
    return out


def goal_tracks(sim, t: np.ndarray) -> list[np.ndarray]:
    """Each goal beacon's position at every recorded time, (T, 2) per goal."""
    return [np.array([sim.goal_positions(tk)[g] for tk in t]) for g in range(len(sim.goals))]


def follower_slots(sc: Scenario, tel: np.ndarray | None, names: tuple[str, ...]) -> np.ndarray | None:
    """The slot each robot of a leader-follower run is given, by the app's own definition: lft's
    slots transformed by each follower's obstacle density, psi_i(eta_i) (eq. 10-11, eta from
    the telemetry, 0 before a robot's first step; the seed applies the new bias at once, the
    app approaches it at bias_rate_mps), (T, N, 2); observer-lf's fixed offsets, (N, 2); None for another app."""
    import random
    from firmware_py.app import get_app
    from .scenario_app import geometry_of
    n, lead = sc.run.robots, sc.formation.leader
    if not 0 <= lead < n or n < 2:
        return None
    app = get_app(sc.app.name)(lead, n, dict(sc.app.params), geometry_of(sc.robot), random.Random(0))
    if hasattr(app, "slot_target"):                                  # lft
        if tel is None or "eta" not in names:
            return np.array(app.slots0, dtype=float)
        eta = np.nan_to_num(tel[:, :, names.index("eta")], nan=0.0)     # NaN before a robot's first step: eta 0
        return np.array([[app.slot_target(i, float(e)) for i, e in enumerate(row)] for row in eta])
    if hasattr(app, "offsets"):                                      # observer-lf
        return np.array(app.offsets, dtype=float)
    return None


def _clean(x):
    """JSON-safe: numpy scalars to Python, NaN/inf to None."""
    if isinstance(x, dict):
        return {k: _clean(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_clean(v) for v in x]
    if isinstance(x, np.generic):
        x = x.item()
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def telemetry_metrics(t: np.ndarray, poses: np.ndarray, tel: np.ndarray,
                      names: tuple[str, ...]) -> tuple[dict, dict[str, np.ndarray]]:
    """Figures from what the apps published: the followers' estimate of the leader's position
    (observer-lf) against the truth over the last 5 s, and the obstacle density eta (lft's E_A);
    and their series over time (means over the followers)."""
    out, series = {}, {}
    col = {n: k for k, n in enumerate(names)}
    if len(t) and {"leader_x_est", "leader_y_est"} <= set(col):
        est = tel[:, 1:, [col["leader_x_est"], col["leader_y_est"]]]          # followers
        err = np.hypot(*(est - poses[:, :1, :2]).transpose(2, 0, 1))          # (T, N-1)
        last = t >= t[-1] - 5.0
        out["estimation_error_final"] = float(np.nanmean(err[last])) if np.isfinite(err[last]).any() else None
        series[EST_SERIES] = _row_nanmean(err)
    if len(t) and "eta" in col:
        eta = tel[:, 1:, col["eta"]]
        out["obstacle_density_mean"] = float(np.nanmean(eta)) if np.isfinite(eta).any() else None
        series[E_A_SERIES] = _row_nanmean(eta)
    return out, series


def _row_nanmean(a: np.ndarray) -> np.ndarray:
    """Mean of each row over its finite values; NaN where a row has none (no warning)."""
    ok = np.isfinite(a)
    n = ok.sum(axis=1)
    return np.where(n > 0, np.where(ok, a, 0.0).sum(axis=1) / np.maximum(n, 1), np.nan)


E_D_SERIES, GROUPS_SERIES = "formation error E_D", "groups (links < 1.5 d_u)"
E_O_SERIES, E_A_SERIES = "orientation error E_O", "obstacle density E_A"
EST_SERIES, ENERGY_SERIES = "estimation error [m]", "energy"
LATTICE_SERIES = "lattice quality"
SLOT_SERIES = "slot error (seed 001 E_D)"       # in the series dict, not in series.csv
# series.csv's column for each series (plot labels stay readable; columns stay machine-friendly)
SERIES_COLUMNS = {E_D_SERIES: "formation_error", ENERGY_SERIES: "energy_m2", GROUPS_SERIES: "groups",
                  E_O_SERIES: "orientation_error", E_A_SERIES: "obstacle_density",
                  EST_SERIES: "estimation_error_m", LATTICE_SERIES: "lattice_quality"}


MAX_OVERRUN_FRACTION = 0.001     # a real-time run whose robots skipped more ticks than this did not keep real time


def realtime_report(result, robots: int) -> dict | None:
    """How a real-time run kept the wall clock (None in lockstep): ``kept`` is false when the
    host fell more than the tolerance behind, slipped its clock, or robots overran more than
    MAX_OVERRUN_FRACTION of their ticks (the CLI then exits with status 3)."""
    rt = result.realtime
    if rt is None:
        return None
    ticks = result.ticks * max(1, len(result.joined))
    total = int(result.robot_overruns.sum()) if result.robot_overruns is not None else 0
    injected = int(result.overruns_injected.sum()) if getattr(result, "overruns_injected", None) is not None else 0
    overruns = total - injected           # the ticks a scheduled hang made a robot skip are the fault's
    fraction = overruns / ticks if ticks else 0.0
    return {"kept": bool(result.host_lag_events == 0 and rt.lag_max_s <= rt.tolerance_s
                         and fraction <= MAX_OVERRUN_FRACTION),
            "tolerance_s": rt.tolerance_s, "lag_max_s": rt.lag_max_s, "behind_s": rt.behind_s,
            "slipped_s": rt.slipped_s, "lag_events": result.host_lag_events,
            "robot_overruns": overruns, "robot_ticks": ticks, "overrun_fraction": fraction,
            "robot_overruns_injected": injected}


def compute_metrics(sc: Scenario, sim, result, failed,
                    telemetry: tuple[str, ...] = ()) -> tuple[dict, dict[str, np.ndarray]]:
    """metrics.json's content, and the time series behind it (E_D, tension energy, groups)."""
    t, poses = result.t, result.poses
    c = sim.counters
    radio = sim.radio.counters()
    metrics: dict = {
        "scenario": sc.name, "robots": sc.run.robots, "clock": sc.run.clock, "bus": sc.run.bus,
        "seed": sc.run.seed, "app": sc.app.name,
        "duration_s": float(t[-1]) if len(t) else 0.0,
        "completed": bool(result.completed), "interrupted": bool(result.interrupted),
        "wall_s": result.wall_s, "total_wall_s": result.extra.get("total_wall_s"),
        "realtime_factor": (float(t[-1]) / result.wall_s) if len(t) and result.wall_s > 0 else None,
        "robot_ticks_per_s": (result.ticks * sc.run.robots / result.wall_s) if result.wall_s > 0 else None,
        "formation_error_mean": None, "formation_error_final": None, "convergence_time_s": None,
        "shape_error_final": None,
        "min_pair_distance_m": mt.min_pair_distance(poses) if len(t) else None,
        "collisions": int(sim.collisions.total),
        "collisions_robot_robot": int(sim.collisions.robot_robot),
        "collisions_robot_obstacle": int(sim.collisions.robot_obstacle),
        "deadline_misses": int(result.deadline_misses.sum()),
        "deadline_misses_by_robot": result.deadline_misses.tolist(),
        "messages": {k: radio[k] for k in ("sent", "delivered", "dropped")},
        "radio_broadcasts": c.radio_broadcasts,
        "links": {"radio": radio, **{k: v.as_dict() for k, v in sim.link_stats.items()}},
        "transport": {"bundles_out": c.bundles_out, "bundles_in": c.bundles_in, "malformed": c.malformed,
                "stale": c.stale, "motor_requests_rejected": sim.board.rejected,
                **({"bytes_out": result.extra["bundle_bytes"]["out"], "bytes_in": result.extra["bundle_bytes"]["in"]}
                   if "bundle_bytes" in result.extra else {})},
        "host_lag_events": result.host_lag_events,
        "robot_overruns": int(result.robot_overruns.sum()) if result.robot_overruns is not None else 0,
        "robot_overruns_by_robot": result.robot_overruns.tolist() if result.robot_overruns is not None else [],
        "realtime": realtime_report(result, sc.run.robots),
        "robots_join_s": result.extra.get("join_s"),     # first robot spawned until the last one joined
        "robots_exit_s": result.extra.get("exit_s"),     # end of run until the last robot process exited
        "robots_joined": len(result.joined),
        "robots_died": list(result.deaths) if result.deaths else [{"robot": r, "t_s": ts, "cause": "lost"}
                                                                   for r, ts in result.died],
        "robots_rejoined": [{"robot": r, "t_s": ts} for r, ts in result.rejoined],
        "rtt_ms": rtt_report(result.rtt_s),
        "downtime_s": result.downtime_s.tolist() if result.downtime_s is not None else None,
        "robots_failed": [{"robot": r.robot_id, "returncode": r.returncode} for r in failed],
        "trajectory_sha256": mt.trajectory_sha256(t, poses),
        "endpoints": result.extra.get("endpoint"),       # where tools could attach while it ran
    }
    series: dict[str, np.ndarray] = {}
    if sc.formation.shape == "lattice" and len(t):
        lm, ls = mt.lattice_metrics(t, poses, sc.formation.edge_m, goal_tracks(sim, t))
        metrics.update(lm)
        series[GROUPS_SERIES] = ls["groups"]
        series[LATTICE_SERIES] = ls["lattice"]
    if sc.world.finish_x_m is not None and len(t):
        past = poses[:, :, 0] > sc.world.finish_x_m
        done = np.flatnonzero(past.all(axis=1))
        metrics["finish_time_s"] = float(t[done[0]]) if len(done) else None
        metrics["finish_count"] = int(past[-1].sum())
    if telemetry and "telemetry" in result.extra:
        tm, ts = telemetry_metrics(t, poses, result.extra["telemetry"], telemetry)
        metrics.update(tm)
        series.update(ts)
    if "can" in result.extra:
        metrics["can"] = result.extra["can"]
    form = formation_of(sc)
    if form is not None and len(t):
        edges, desired, shape, edge_m = form
        pts = measured_points(sc, poses)
        fm, series[E_D_SERIES] = mt.formation_metrics(t, pts, edges, desired, shape, edge_m)
        metrics.update({k: fm[k] for k in ("formation_error_mean", "formation_error_final",
                                           "convergence_time_s", "shape_error_final")})
        series[ENERGY_SERIES] = np.array([mt.tension_energy(p, edges, desired) for p in pts])
        metrics["energy_final"] = float(series[ENERGY_SERIES][-1])
    if sc.formation.leader >= 0 and len(t):
        series[E_O_SERIES] = mt.orientation_error_series(poses, sc.formation.leader)
        metrics["orientation_error_mean"] = float(np.mean(series[E_O_SERIES]))
        slots = follower_slots(sc, result.extra.get("telemetry") if telemetry else None, tuple(telemetry))
        if slots is not None:
            series[SLOT_SERIES] = mt.slot_error_series(poses, slots, sc.formation.leader, sc.formation.edge_m)
            metrics["slot_error_mean"] = float(np.mean(series[SLOT_SERIES]))
    return _clean(metrics), series


def write_trajectory(out_dir: Path, t: np.ndarray, poses: np.ndarray) -> None:
    np.savez_compressed(out_dir / "trajectory.npz", t=t, poses=poses)
    with open(out_dir / "trajectory.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["t_s", "robot", "x_m", "y_m", "theta_rad"])
        for k in range(len(t)):
            for i in range(poses.shape[1]):
                x, y, th = poses[k, i]
                w.writerow([repr(float(t[k])), i, repr(float(x)), repr(float(y)), repr(float(th))])


def rtt_report(rtt_s) -> dict | None:
    """Round trips (a robot's sensor bundle out, its answer in; wall clock, robot compute
    included): over all robots and each robot's median."""
    if not rtt_s or not any(rtt_s):
        return None
    allv = np.concatenate([np.asarray(x, dtype=float) for x in rtt_s if x])
    return {"median": 1000 * float(np.median(allv)), "p99": 1000 * float(np.percentile(allv, 99)),
            "max": 1000 * float(allv.max()),
            "by_robot_median": [1000 * float(np.median(x)) if x else None for x in rtt_s]}


def write_events(out_dir: Path, sim, result=None) -> None:
    """events.jsonl: every injected fault switching on or off (and the radio windows scheduled),
    and every robot going down (cause: lost, reboot, hang) and coming back, with what the host
    did to its process (kill, start, stop, resume, and exits it judged)."""
    events = list(sim.faults.events) if sim.faults is not None else []
    events += list(getattr(result, "events", None) or [])
    events.sort(key=lambda e: e["t_s"])          # stable: at one instant, in the order they happened
    with open(out_dir / "events.jsonl", "w") as f:
        for ev in events:
            f.write(json.dumps(_clean(ev)) + "\n")


def write_telemetry(out_dir: Path, t: np.ndarray, tel: np.ndarray, names: tuple[str, ...]) -> None:
    with open(out_dir / "telemetry.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["t_s", "robot", *names])
        for k in range(len(t)):
            for i in range(tel.shape[1]):
                w.writerow([repr(float(t[k])), i, *(repr(float(v)) for v in tel[k, i])])


def write_results(out_dir: Path, sc: Scenario, result, metrics: dict, series: dict[str, np.ndarray],
                  sim=None, telemetry: tuple[str, ...] = ()) -> None:
    write_trajectory(out_dir, result.t, result.poses)
    if telemetry and "telemetry" in result.extra:
        write_telemetry(out_dir, result.t, result.extra["telemetry"], telemetry)
    if sim is not None:
        write_events(out_dir, sim, result)
    (out_dir / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")
    form = formation_of(sc)
    edges = form[0] if form is not None else ()
    if ENERGY_SERIES in series:
        np.savetxt(out_dir / "energy.csv", np.column_stack([result.t, series[ENERGY_SERIES]]), delimiter=",",
                   header="t_s,energy_m2", comments="")
    if series:
        write_series(out_dir, result.t, series)
    offsets = obstacle_tracks(sim.world, result.t) if sim is not None else None
    if offsets is not None:
        write_obstacles(out_dir, result.t, offsets, sim.world.moving)
    plotted = {k: series[k] for k in (E_D_SERIES, E_O_SERIES, E_A_SERIES, LATTICE_SERIES) if k in series}
    if len(result.t):
        from .plots import plot_run
        obstacles = [ob.to_dict() if hasattr(ob, "to_dict") else ob for ob in sc.world.obstacles]
        arena = None if sc.world.arena in (None, "none") else sc.world.arena
        lattice = sc.formation.edge_m if sc.formation.shape == "lattice" else None
        plot_run(out_dir / "plot.png", result.t, result.poses, obstacles=obstacles, arena=arena,
                 edges=edges, series=plotted, title=f"{sc.name}: {sc.run.robots} robots, {sc.app.name}",
                 threshold=0.05 if E_D_SERIES in plotted else None, obstacle_offsets=offsets,
                 goals=goal_tracks(sim, result.t) if sim is not None else (),
                 secondary=_secondary(series), lattice_d_u=lattice, outages=outages(result))


def outages(result) -> list[tuple[int, float, float | None, str]]:
    """(robot, down at, back at or None, cause) for every time a robot went down."""
    out = []
    back = list(getattr(result, "rejoined", None) or [])
    for d in getattr(result, "deaths", None) or [{"robot": r, "t_s": ts, "cause": "lost"} for r, ts in result.died]:
        up = next((b for b in back if b[0] == d["robot"] and b[1] >= d["t_s"]), None)
        if up is not None:
            back.remove(up)
        out.append((d["robot"], d["t_s"], None if up is None else up[1], d["cause"]))
    return out


def _secondary(series: dict[str, np.ndarray]) -> dict[str, np.ndarray] | None:
    """The series drawn on plot.png's right-hand axis (another unit than the 0..1 errors)."""
    for key, label in ((ENERGY_SERIES, "tension energy [m²]"), (EST_SERIES, EST_SERIES),
                       (GROUPS_SERIES, GROUPS_SERIES)):
        if key in series:
            return {label: series[key]}
    return None


def write_series(out_dir: Path, t: np.ndarray, series: dict[str, np.ndarray]) -> None:
    """series.csv: t_s and every metric series of the run, one row per control tick."""
    names = [k for k in SERIES_COLUMNS if k in series]
    with open(out_dir / "series.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["t_s", *(SERIES_COLUMNS[k] for k in names)])
        for k in range(len(t)):
            w.writerow([repr(float(t[k])), *(repr(float(series[n][k])) for n in names)])


def obstacle_tracks(world, t: np.ndarray) -> np.ndarray | None:
    """(T, K, 2) m: every obstacle's displacement at each recorded time; None if none moves."""
    if not world.moving.any():
        return None
    return np.array([world.offsets(tk) for tk in t]).reshape(len(t), len(world.obstacles), 2)


def write_obstacles(out_dir: Path, t: np.ndarray, offsets: np.ndarray, moving: np.ndarray) -> None:
    """obstacles.csv: each moving obstacle's displacement from its defined position over time."""
    with open(out_dir / "obstacles.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["t_s", "obstacle", "dx_m", "dy_m"])
        for k in range(len(t)):
            for o in np.flatnonzero(moving):
                w.writerow([repr(float(t[k])), int(o), repr(float(offsets[k, o, 0])), repr(float(offsets[k, o, 1]))])


def _fmt(x, spec: str = ".3f", unit: str = "") -> str:
    return "n/a" if x is None else f"{x:{spec}}{unit}"


def realtime_line(rt: dict) -> str:
    """The summary's verdict on a real-time run."""
    over = f"robot overruns {rt['robot_overruns']} of {rt['robot_ticks']} ticks ({100 * rt['overrun_fraction']:.2f} %)"
    if rt.get("robot_overruns_injected"):
        over += f", and {rt['robot_overruns_injected']} ticks skipped in injected hangs"
    if rt["kept"]:
        return f"kept (lag at most {1000 * rt['lag_max_s']:.0f} ms; {over})"
    why = [f"lag up to {rt['lag_max_s']:.2f} s (tolerance {rt['tolerance_s']:g} s)",
           f"{rt['behind_s']:.1f} s of the run more than the tolerance behind"]
    if rt["lag_events"]:
        why.append(f"clock slipped {rt['lag_events']} times ({rt['slipped_s']:.1f} s)")
    why.append(over)
    return "NOT KEPT: " + "; ".join(why) + " -- the results do not show real-time behaviour"


def watch_line(out_dir: Path) -> str:
    """How to look at the run, for the files it has."""
    how = []
    if (out_dir / "run.mcap").exists():
        how.append("run.mcap (open in Foxglove)")
    if (out_dir / "replay.html").exists():
        how.append(f"replay.html (shoal view {out_dir})")
    return ", ".join(how)


def endpoints_line(ep: dict) -> str:
    """Where the run's bus was: the zenoh router (keys under shoal/<run id>/) or the CAN hub."""
    if "can_hub" in ep:
        return f"CAN hub socketcand {ep['can_hub']} (channels robot0..), run id {ep['run_id']}"
    return f"zenoh router {ep['zenoh_router']} (keys shoal/{ep['run_id']}/**)"


def robots_line(m: dict) -> str:
    """How many joined, died (and of what), came back, exited with an error."""
    died = m["robots_died"]
    causes: dict[str, int] = {}
    for d in died:
        causes[d.get("cause", "lost")] = causes.get(d.get("cause", "lost"), 0) + 1
    how = f" ({', '.join(f'{k} {v}' for k, v in sorted(causes.items()))})" if died else ""
    back = m.get("robots_rejoined") or []
    return (f"{m['robots_joined']} joined, {len(died)} went down{how}, {len(back)} came back, "
            f"{len(m['robots_failed'])} exited with an error")


def summary(metrics: dict, out_dir: Path) -> str:
    m = metrics
    status = "completed" if m["completed"] else ("interrupted" if m["interrupted"] else "incomplete")
    reached = ""
    if m["shape_error_final"] is not None:
        ok = m["formation_error_final"] < 0.05 and m["shape_error_final"] < 0.05
        reached = "formation reached" if ok else (
            "edges right but shape wrong: folded or still settling" if m["formation_error_final"] < 0.05
            else "formation NOT reached")
    rows = [
        ("run", f"{m['scenario']}: {m['robots']} robots, {m['app']}, {m['clock']}, {m['bus']}, seed {m['seed']} ({status})"),
        ("time", f"{_fmt(m['duration_s'], '.1f', ' s')} simulated in {_fmt(m['wall_s'], '.1f', ' s')} wall "
                 f"({_fmt(m['realtime_factor'], '.1f', 'x')} real time, {_fmt(m['robot_ticks_per_s'], '.0f')} robot-ticks/s)"),
        *([("formation error E_D", f"final {_fmt(m['formation_error_final'])}, mean {_fmt(m['formation_error_mean'])}"),
           ("convergence time", _fmt(m["convergence_time_s"], ".1f", " s") if m["convergence_time_s"] is not None
            else "never (E_D >= 0.05 at the end)"),
           ("shape error", f"final {_fmt(m['shape_error_final'])}  {reached}")]
          if m["formation_error_final"] is not None else []),
        *([("orientation error E_O", _fmt(m["orientation_error_mean"]))] if "orientation_error_mean" in m else []),
        *([("slot error", f"mean {_fmt(m['slot_error_mean'])} (seed 001's E_D: followers against their slots)")]
          if "slot_error_mean" in m else []),
        *([("estimation error", _fmt(m["estimation_error_final"], ".3f", " m (final)"))]
          if "estimation_error_final" in m else []),
        *([("obstacle density E_A", _fmt(m["obstacle_density_mean"]))] if "obstacle_density_mean" in m else []),
        *([("lattice quality", f"final {_fmt(m['lattice_quality_final'])}"),
           ("groups", f"final {m['groups_final']}, max {m['groups_max']}"
                      + (f", one group from {m['one_group_at_s']:.1f} s" if m.get("one_group_at_s") is not None else "")),
           ("goal reached", _fmt(m["goal_reached_time_s"], ".1f", " s") if not isinstance(m["goal_reached_time_s"], list)
            else ", ".join(_fmt(x, ".1f", " s") for x in m["goal_reached_time_s"]))]
          if "lattice_quality_final" in m else []),
        *([("finish line", (f"all {m['robots']} past it at {m['finish_time_s']:.1f} s" if m["finish_time_s"] is not None
                            else f"{m['finish_count']} of {m['robots']} past it at the end"))]
          if "finish_count" in m else []),
        ("min pair distance", _fmt(m["min_pair_distance_m"], ".3f", " m")),
        ("collisions", str(m["collisions"])),
        *([("real time", realtime_line(m["realtime"]))] if m.get("realtime") else [("deadline misses", str(m["deadline_misses"]))]),
        *([("round trip", f"median {m['rtt_ms']['median']:.1f} ms, p99 {m['rtt_ms']['p99']:.1f} ms, "
                          f"max {m['rtt_ms']['max']:.0f} ms (bundle out to answer in)")] if m.get("rtt_ms") else []),
        ("radio messages", f"sent {m['messages']['sent']}, delivered {m['messages']['delivered']}, dropped {m['messages']['dropped']}"),
        ("robots", robots_line(m)),
        ("trajectory sha256", m["trajectory_sha256"][:16] + "…"),
        *([("endpoints", endpoints_line(m["endpoints"]))] if m.get("endpoints") else []),
        ("results", str(out_dir)),
        *([("watch", watch_line(out_dir))] if watch_line(out_dir) else []),
    ]
    width = max(len(k) for k, _ in rows)
    return "\n".join(f"  {k:<{width}}  {v}" for k, v in rows)
