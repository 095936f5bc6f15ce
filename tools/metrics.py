"""Run metrics computed on the host from the logged trajectory (experiment side, never on robots).

Shapes: ``t`` (T,) s; ``poses`` (T, N, 3) rows [x m, y m, theta rad]; ``edges`` E pairs (i, j)
of robot ids; ``desired`` (E,) m, desired distance of each edge; ``shape`` (N, 2) m, desired
position of each robot (any rotation, translation or reflection of it counts as correct).

The functions are generic in the formation: the caller supplies the graph, the desired
distances and the desired shape (for the seed-000 polygon, from firmware_py.formation).
"""
from __future__ import annotations

import hashlib
from typing import Sequence

import numpy as np

CONVERGED_E_D = 0.05        # E_D below this counts as "in formation"
FINAL_WINDOW_S = 5.0        # "final" values average over the last this many seconds
_PAIR_CHUNK_ELEMS = 4_000_000   # bound on T_chunk * N * N temporaries in min_pair_distance

Edges = Sequence[tuple[int, int]]


def formation_error_series(poses: np.ndarray, edges: Edges, desired: np.ndarray) -> np.ndarray:
    """Seed 001's E_D per sample, normalised per edge by its desired distance: (T,), unitless.

    E_D(t) = mean over robots i with neighbours of [ mean over j in N_i of |r_ij - d_ij| / d_ij ].
    All NaN when there are no edges.
    """
    poses = np.asarray(poses, dtype=np.float64)
    n_t, n = poses.shape[:2]
    if len(edges) == 0:
        return np.full(n_t, np.nan)
    ij = np.asarray(edges, dtype=np.intp).reshape(-1, 2)
    d = np.asarray(desired, dtype=np.float64).reshape(-1)
    if d.shape[0] != ij.shape[0] or np.any(d <= 0):
        raise ValueError("desired must hold one positive distance per edge")
    r = np.linalg.norm(poses[:, ij[:, 1], :2] - poses[:, ij[:, 0], :2], axis=-1)   # (T, E)
    err = np.abs(r - d) / d
    incidence = np.zeros((n, ij.shape[0]))       # robot x edge, 1 at both ends
    incidence[ij[:, 0], np.arange(ij.shape[0])] = 1.0
    incidence[ij[:, 1], np.arange(ij.shape[0])] = 1.0
    degree = incidence.sum(axis=1)
    has = degree > 0
    per_robot = (err @ incidence.T)[:, has] / degree[has]     # (T, N with neighbours)
    return per_robot.mean(axis=1)


def shape_error(positions: np.ndarray, shape: np.ndarray, edge_m: float) -> float:
    """RMS distance (in units of edge_m) of positions (N, 2) from shape (N, 2) after the best
    rotation, reflection and translation (orthogonal Procrustes, no scaling).

    Unlike E_D it sees the whole shape, so a folded false formation whose graph edges are
    nearly right still scores high.
    """
    p = np.asarray(positions, dtype=np.float64)[:, :2]
    s = np.asarray(shape, dtype=np.float64)[:, :2]
    if p.shape != s.shape:
        raise ValueError(f"positions {p.shape} and shape {s.shape} differ")
    pc, sc = p - p.mean(axis=0), s - s.mean(axis=0)
    u, _, vt = np.linalg.svd(pc.T @ sc)
    rot = u @ vt        # no det correction: reflections are allowed (the graph is unoriented)
    resid = pc @ rot - sc
    return float(np.sqrt(np.mean(np.sum(resid * resid, axis=1))) / edge_m)


def convergence_time(t: np.ndarray, series: np.ndarray,
                     threshold: float = CONVERGED_E_D) -> float | None:
    """First time (s) from which the series stays below threshold to the end; None if it is
    not below at the end. NaN counts as not below."""
    below = np.asarray(series, dtype=np.float64) < threshold
    if below.size == 0 or not below[-1]:
        return None
    above = np.flatnonzero(~below)
    return float(t[0] if above.size == 0 else t[above[-1] + 1])


def min_pair_distance(poses: np.ndarray) -> float:
    """Smallest centre distance (m) between any two robots at any sample; inf for N < 2."""
    xy = np.asarray(poses, dtype=np.float64)[..., :2]
    n_t, n = xy.shape[:2]
    if n < 2 or n_t == 0:
        return float("inf")
    iu = np.triu_indices(n, k=1)
    chunk = max(1, _PAIR_CHUNK_ELEMS // (n * n))   # bounded memory for 1000 robots
    best = np.inf
    for a in range(0, n_t, chunk):
        block = xy[a:a + chunk]
        diff = block[:, :, None, :] - block[:, None, :, :]
        d2 = np.einsum("tijk,tijk->tij", diff, diff)[:, iu[0], iu[1]]
        best = min(best, float(d2.min()))
    return float(np.sqrt(best))


def final_mean(t: np.ndarray, series: np.ndarray, window_s: float = FINAL_WINDOW_S) -> float:
    """Mean of the finite samples with t >= t[-1] - window_s; NaN if there are none."""
    t = np.asarray(t, dtype=np.float64)
    y = np.asarray(series, dtype=np.float64)
    if t.size == 0:
        return float("nan")
    tail = y[(t >= t[-1] - window_s) & np.isfinite(y)]
    return float(tail.mean()) if tail.size else float("nan")


def trajectory_sha256(t: np.ndarray, poses: np.ndarray) -> str:
    """Hex sha256 of t then poses as C-contiguous little-endian float64 bytes, so identical runs
    (lockstep, same seed) give identical hashes, whatever the arrays' memory layout."""
    h = hashlib.sha256()
    for a in (t, poses):
        h.update(np.ascontiguousarray(a, dtype="<f8").tobytes())
    return h.hexdigest()


def formation_metrics(t: np.ndarray, poses: np.ndarray, edges: Edges, desired: np.ndarray,
                      shape: np.ndarray | None, edge_m: float) -> tuple[dict, np.ndarray]:
    """Summary metrics of a run and the E_D series (T,).

    Keys: formation_error_mean (time mean of E_D), formation_error_final (mean over the last
    FINAL_WINDOW_S), convergence_time_s (None if E_D does not end below CONVERGED_E_D),
    shape_error_final (of the final positions, in edge lengths), min_pair_distance_m. Values
    are JSON-safe: floats or None. Without edges (formation "none") the formation fields are
    None, and shape_error_final is None without a shape.
    """
    poses = np.asarray(poses, dtype=np.float64)
    series = formation_error_series(poses, edges, desired)
    has_formation = len(edges) > 0 and bool(np.any(np.isfinite(series)))
    out = {
        "formation_error_mean": _finite(np.nanmean(series)) if has_formation else None,
        "formation_error_final": _finite(final_mean(t, series)) if has_formation else None,
        "convergence_time_s": convergence_time(t, series) if has_formation else None,
        "shape_error_final": (_finite(shape_error(poses[-1, :, :2], shape, edge_m))
                              if shape is not None and len(poses) else None),
        "min_pair_distance_m": _finite(min_pair_distance(poses)),
    }
    return out, series


def _finite(x: float) -> float | None:
    """float(x), or None for NaN and inf (JSON has neither)."""
    x = float(x)
    return x if np.isfinite(x) else None


# --------------------------------------------------------------------------- swarm (lattice) metrics

def _pair_distances(positions: np.ndarray) -> np.ndarray:
    """(N, N) centre distances of one snapshot (positions (N, 2))."""
    d = positions[:, None, :] - positions[None, :, :]
    return np.hypot(d[..., 0], d[..., 1])


def lattice_links(positions: np.ndarray, d_u: float,
                  r: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The pairs lattice_quality judges at one instant: (i, j) of every pair closer than
    1.3 d_u, and whether its distance is within 10 % of d_u. ``r``: the snapshot's (N, N)
    distances, if already computed."""
    if r is None:
        r = _pair_distances(np.asarray(positions, dtype=float)[:, :2])
    i, j = np.nonzero(np.triu(r < 1.3 * d_u, 1))
    return i, j, np.abs(r[i, j] - d_u) <= 0.1 * d_u


def lattice_quality(positions: np.ndarray, d_u: float, r: np.ndarray | None = None) -> float | None:
    """Of the pairs closer than 1.3 d_u, the fraction whose distance is within 10 % of d_u
    (a perfect triangle lattice scores 1: its next ring sits at 1.73 d_u). None with no pair."""
    ok = lattice_links(positions, d_u, r)[2]
    return float(np.mean(ok)) if len(ok) else None


def groups(positions: np.ndarray, link_m: float, r: np.ndarray | None = None) -> int:
    """Connected components of the graph linking robots closer than ``link_m``."""
    if r is None:
        r = _pair_distances(np.asarray(positions, dtype=float)[:, :2])
    n = len(r)
    parent = list(range(n))

    def find(a: int) -> int:
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a
    for i, j in zip(*np.nonzero(np.triu(r < link_m, 1))):
        parent[find(int(i))] = find(int(j))
    return len({find(i) for i in range(n)})


def goal_reached_time(t: np.ndarray, poses: np.ndarray, goal_xy: np.ndarray, radius_m: float = 1.0) -> float | None:
    """First time the swarm's centroid is within ``radius_m`` of the goal; ``goal_xy`` (T, 2)
    (a moving goal) or (2,). None if never."""
    c = poses[:, :, :2].mean(axis=1)
    g = np.broadcast_to(np.asarray(goal_xy, dtype=float), c.shape)
    hit = np.flatnonzero(np.hypot(*(c - g).T) <= radius_m)
    return float(t[hit[0]]) if len(hit) else None


def lattice_metrics(t: np.ndarray, poses: np.ndarray, d_u: float, goals_xy: list[np.ndarray] = ()) -> tuple[dict, dict]:
    """Seed 004's figures: lattice quality and groups at the end (and both over time), the
    time the school became one group for good (``one_group_at_s``, None if it is not one group
    at the end), time the centroid reached each goal (``goals_xy``: per goal, (T, 2) positions)."""
    quality, counts = [], []
    for p in poses:                                   # one distance matrix per tick serves both
        r = _pair_distances(np.asarray(p, dtype=float)[:, :2])
        quality.append(lattice_quality(p, d_u, r))
        counts.append(groups(p, 1.5 * d_u, r))
    series = {"groups": np.array(counts),
              "lattice": np.array([np.nan if q is None else q for q in quality])}
    m = {"lattice_quality_final": lattice_quality(poses[-1], d_u),
         "groups_final": int(series["groups"][-1]), "groups_max": int(series["groups"].max()),
         "one_group_at_s": stays_from(t, series["groups"] == 1)}
    reached = [goal_reached_time(t, poses, g) for g in goals_xy]
    m["goal_reached_time_s"] = reached[0] if len(reached) == 1 else (reached or None)
    return m, series


def slot_error_series(poses: np.ndarray, slots: np.ndarray, leader: int, b_d_m: float = 1.0) -> np.ndarray:
    """Seed 001's E_D (eq. 13) against the slots the followers are given, per sample: (T,).

    E_D(t) = 1 / (|b_D| N_F) sum over followers i of [ mean over the other robots j of
    | |p_j - p_i| - |b'_ij| | ],  b'_ij = s_j - s_i,

    with ``slots`` the slot of every robot (leader's frame; only differences count), (N, 2) or
    per sample (T, N, 2) when they change (lft's transformation); the graph fully connected,
    as in the seed's S1 experiments; ``b_d_m`` the formation's scale |b_D|. Unlike
    formation_error_series it leaves the leader out and judges the followers against their
    current (transformed) slots. NaN for fewer than 2 robots.
    """
    p = np.asarray(poses, dtype=np.float64)[..., :2]
    n_t, n = p.shape[:2]
    if n < 2:
        return np.full(n_t, np.nan)
    s = np.broadcast_to(np.asarray(slots, dtype=np.float64)[..., :2], (n_t, n, 2))
    d = np.linalg.norm(p[:, None, :, :] - p[:, :, None, :], axis=-1)          # (T, N, N): [i, j]
    b = np.linalg.norm(s[:, None, :, :] - s[:, :, None, :], axis=-1)
    per_robot = np.abs(d - b).sum(axis=2) / (n - 1)                           # the diagonal is 0
    followers = [i for i in range(n) if i != leader]
    return per_robot[:, followers].mean(axis=1) / b_d_m


def stays_from(t: np.ndarray, ok: np.ndarray) -> float | None:
    """First time from which ``ok`` (T,) bools holds to the end; None if it does not hold at
    the end (e.g. the time a school becomes one group for good)."""
    ok = np.asarray(ok, dtype=bool)
    if ok.size == 0 or not ok[-1]:
        return None
    bad = np.flatnonzero(~ok)
    return float(t[0] if bad.size == 0 else t[bad[-1] + 1])


def tension_energy(positions: np.ndarray, edges, desired: np.ndarray, k: float = 1.0) -> float:
    """Seed 000's total tension energy: sum over formation edges of k (r_ij - d_ij)^2 (m^2 for k = 1)."""
    p = np.asarray(positions, dtype=float)[:, :2]
    i, j = np.array(edges, dtype=int).T
    r = np.hypot(*(p[j] - p[i]).T)
    return float(k * np.sum((r - desired) ** 2))


def orientation_error_series(poses: np.ndarray, leader: int) -> np.ndarray:
    """Seed 001's E_O at each time (T,): mean over followers of |theta_i - theta_L| / pi."""
    th = poses[:, :, 2]
    d = np.angle(np.exp(1j * (th - th[:, [leader]])))
    followers = [i for i in range(th.shape[1]) if i != leader]
    return np.mean(np.abs(d[:, followers]), axis=1) / np.pi


def orientation_error_mean(poses: np.ndarray, leader: int) -> float:
    """Seed 001's E_O, time-averaged."""
    return float(np.mean(orientation_error_series(poses, leader)))

