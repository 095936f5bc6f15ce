"""replay.html: a run played back in any browser, from one self-contained file.

The page (``replay_template.html``, plain JavaScript and a canvas, no library) carries the run
inline: a JSON header (arena, obstacles, goals, series names, faults, view box) and the arrays
(poses, who sensed whom, moving obstacles, goals, metric series) as one gzip'd, base64 blob the
browser unpacks with its own DecompressionStream. Nothing is fetched, so it works from file://.
It shows the arena, obstacles, robots with their trails and sensed links, a play/pause button
and a time slider, the formation metric below with the faults marked on its timeline. The URL
fragment ``#t=12.5`` opens it paused at that time.
"""
from __future__ import annotations

import base64
import gzip
import json
import math
from pathlib import Path
from typing import Sequence

import numpy as np

REPLAY_NAME = "replay.html"
TEMPLATE = Path(__file__).with_name("replay_template.html")
MARKER = "/*SHOAL_RUN_DATA*/"


def unique_links(counts: np.ndarray, ids: np.ndarray) -> np.ndarray:
    """(L, 2) undirected pairs i < j that sensed each other in either direction, sorted."""
    n = len(counts)
    src = np.repeat(np.arange(n), counts)
    ids = np.asarray(ids, np.int64)
    a, b = np.minimum(src, ids), np.maximum(src, ids)
    keep = a != b
    if not keep.any():
        return np.zeros((0, 2), np.int64)
    m = max(n, int(b.max()) + 1)
    key = np.unique(a[keep] * m + b[keep])           # one integer per pair: a fast 1-D unique
    return np.column_stack([key // m, key % m])


def _finite_or_none(x: float):
    return x if math.isfinite(x) else None


def build_payload(t: np.ndarray, poses: np.ndarray, *, title: str, body_radius_m: float,
                  view: tuple[float, float, float, float], arena=None, obstacles: Sequence[dict] = (),
                  offsets: np.ndarray | None = None, goals: Sequence[np.ndarray] = (),
                  links: Sequence[np.ndarray] | None = None, series: dict[str, np.ndarray] | None = None,
                  metric: str | None = None, faults: Sequence[dict] = (), threshold: float | None = None) -> dict:
    """The page's data: a JSON-safe header and a base64 blob of the arrays it describes."""
    t = np.asarray(t, np.float64)
    poses = np.asarray(poses, np.float64)
    n_t, n = poses.shape[:2]
    parts: list[bytes] = []
    layout: dict[str, dict] = {}

    def add(name: str, arr: np.ndarray, kind: str) -> None:
        arr = np.ascontiguousarray(arr, dtype={"f32": "<f4", "u32": "<u4", "u16": "<u2"}[kind])
        offset = sum(len(p) for p in parts)
        pad = (-offset) % 4                      # typed arrays want aligned offsets
        if pad:
            parts.append(bytes(pad))
            offset += pad
        layout[name] = {"offset": offset, "length": int(arr.size), "type": kind}
        parts.append(arr.tobytes())

    add("t", t, "f32")
    add("poses", poses, "f32")
    if links is not None:
        counts = np.array([len(p) for p in links], np.int64)
        add("link_counts", counts, "u32")
        flat = np.concatenate([np.asarray(p).reshape(-1) for p in links]) if counts.sum() else np.zeros(0)
        add("links", flat, "u16")
    if offsets is not None:
        add("offsets", offsets, "f32")
    for g, track in enumerate(goals):
        add(f"goal{g}", np.broadcast_to(np.asarray(track, float).reshape(-1, 2), (n_t, 2)), "f32")
    names = []
    for name, values in (series or {}).items():
        add(f"series:{name}", np.asarray(values, float), "f32")
        names.append(name)
    header = {
        "title": title, "n": int(n), "frames": int(n_t), "body_radius_m": float(body_radius_m),
        "view": [float(v) for v in view], "arena": None if arena is None else [float(v) for v in arena],
        "obstacles": [dict(o) for o in obstacles], "goals": len(goals), "series": names,
        "metric": metric if metric in names else (names[0] if names else None),
        "threshold": threshold, "layout": layout,
        "faults": [{"t_s": float(e["t_s"]), "label": fault_label(e)} for e in faults],
    }
    blob = gzip.compress(b"".join(parts), compresslevel=6, mtime=0)
    return {"header": header, "blob": base64.b64encode(blob).decode("ascii")}


def fault_label(ev: dict) -> str:
    """A short label for one events.jsonl entry: 'motor stuck start (robots 1, 2)'."""
    bits = [str(ev.get("kind", "fault"))]
    if "mode" in ev:
        bits.append(str(ev["mode"]))
    bits.append(str(ev.get("event", "")))
    robots = ev.get("robots") or ev.get("group")
    if robots is not None:
        bits.append(f"(robots {', '.join(str(r) for r in robots)})")
    return " ".join(b for b in bits if b)


def write_replay(path: Path, payload: dict) -> Path:
    """Put the payload into the template: one HTML file."""
    html = TEMPLATE.read_text()
    data = json.dumps(payload, separators=(",", ":"), allow_nan=False).replace("</", "<\\/")
    path.write_text(html.replace(MARKER, data, 1))
    return path
