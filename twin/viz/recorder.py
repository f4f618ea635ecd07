"""Headless rerun recordings (.rrd) of an :class:`~twin.viz.episode.Episode`.

Entity layout (all under a right-handed, z-up ``world``; time on the ``sim_time`` timeline in
simulated seconds):

- ``world/city/buildings`` (static Mesh3D coloured by height), ``world/city/ground``,
  ``world/city/roads``, ``world/city/sidewalks``, ``world/city/crossings`` (static LineStrips3D);
- ``world/users/{urllc,embb,other}``: one Points3D batch per class, coloured by class and kind;
- ``world/uavs`` (labelled points), ``world/uavs/trails`` (the last ``TRAIL_S`` seconds);
- ``world/links/{los,nlos}``: each served user's link to its UAV;
- ``world/coverage/regions`` (URLLC mobility discs labelled with P_f),
  ``world/coverage/samples/{los,nlos}`` (the estimator's samples, NLoS ones in red);
- ``metrics/...``: throughput, coverage rates, P_f and (with a policy) reward time series.

Per-frame data go in bulk through ``send_columns``; the file is written to a temporary name and
renamed into place when complete.
"""

from __future__ import annotations

import logging
import os
import time
from pathlib import Path
from typing import Any

import numpy as np

from twin.atomic import write_bytes
from twin.errors import TwinError
from twin.viz import layers
from twin.viz.episode import Episode

log = logging.getLogger(__name__)

TIMELINE = "sim_time"
TRAIL_S = 120.0
"""UAV trails show this much of the past [s]."""
UAV_RADIUS_M = 8.0
SAMPLE_RADIUS_M = 0.8

ENTITY_PATHS = (
    "world/city/buildings", "world/city/ground", "world/city/roads", "world/city/sidewalks",
    "world/users/urllc", "world/users/embb", "world/users/other", "world/uavs", "world/uavs/trails",
    "world/links/los", "world/links/nlos", "world/coverage/regions", "world/coverage/samples/los",
    "world/coverage/samples/nlos", "metrics/throughput_mbps", "metrics/coverage/served_urllc",
)
"""Entities every recording of a city with roads, radio and URLLC users holds."""


def _rr() -> Any:
    try:
        import rerun as rr
    except ImportError:
        raise TwinError("rerun-sdk is not installed; install it with 'pip install rerun-sdk'") from None
    return rr


def blueprint(metric_names: list[str]) -> Any:
    """The layout: the 3D city beside the plots (throughput, coverage, P_f, reward)."""
    import rerun.blueprint as rrb

    plots = [rrb.TimeSeriesView(origin="metrics/throughput_mbps", name="throughput [Mbit/s]"),
             rrb.TimeSeriesView(origin="metrics/coverage", name="coverage rates"),
             rrb.TimeSeriesView(origin="metrics/pf", name="URLLC P_f")]
    if "reward" in metric_names:
        plots.append(rrb.TimeSeriesView(origin="metrics/reward", name="reward"))
    return rrb.Blueprint(
        rrb.Horizontal(rrb.Spatial3DView(origin="world", name="city"), rrb.Vertical(*plots), column_shares=[3, 2]),
        collapse_panels=False,
    )


# metric name -> entity path
_METRIC_PATHS = {
    "throughput_mbps": "metrics/throughput_mbps",
    "served_urllc": "metrics/coverage/served_urllc",
    "served_embb": "metrics/coverage/served_embb",
    "verified_urllc": "metrics/coverage/verified_urllc",
    "los_share": "metrics/coverage/los_share",
    "mean_pf_urllc": "metrics/pf/mean_urllc",
    "reward": "metrics/reward",
}


def record(scenario: Any, episode: Episode, out: str | Path) -> dict[str, Any]:
    """Write ``episode`` over ``scenario``'s city to ``out`` (.rrd). Returns facts about the file."""
    rr = _rr()
    out = Path(out)
    if out.suffix != ".rrd":
        raise TwinError(f"{out}: a recording needs the .rrd suffix; e.g. --out run.rrd")
    if not out.parent.exists():
        raise TwinError(f"{out.parent}: no such folder; create it or pick another --out")
    if not episode.frames:
        raise TwinError("nothing to record: the episode has no frames; give --steps >= 1")
    t0 = time.perf_counter()
    rec = rr.RecordingStream("twin", recording_id=f"twin-{episode.scenario_name}-{os.getpid()}-{time.time_ns()}")
    # encoded in memory and written here: the SDK's own file sink reports a full disk on its thread,
    # as log lines, and leaves a torn file; write_atomic names the path and leaves the old file
    stream = rec.binary_stream()
    rec.send_blueprint(blueprint(list(episode.metrics)), make_active=False, make_default=True)
    try:
        rec.send_recording_name(f"{episode.scenario_name} ({episode.pilot}, {len(episode.metric_times)} steps)")
        _log_city(rr, rec, scenario.city)
        _log_users(rr, rec, episode)
        _log_uavs(rr, rec, episode)
        _log_links(rr, rec, episode)
        _log_coverage(rr, rec, episode)
        _log_metrics(rr, rec, episode)
        data = stream.read(flush=True)
    finally:
        rec.disconnect()
    write_bytes(out, data or b"")
    return {"file": str(out), "frames": len(episode.frames), "decision_steps": len(episode.metric_times),
            "seconds": round(time.perf_counter() - t0, 3), "size_mb": round(out.stat().st_size / 2**20, 3),
            "pilot": episode.pilot, "method": episode.method}


# ---------------------------------------------------------------------- layers
def _log_city(rr: Any, rec: Any, city: Any) -> None:
    rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    gv, gf = layers.ground_quad(city.bounds)
    rec.log("world/city/ground", rr.Mesh3D(vertex_positions=gv, triangle_indices=gf,
                                           albedo_factor=(*layers.GROUND_COLOR, 255)), static=True)
    verts, faces, colors, normals = layers.building_soup(city.mesh)
    if len(faces):
        rec.log("world/city/buildings", rr.Mesh3D(vertex_positions=verts, triangle_indices=faces,
                                                  vertex_colors=colors, vertex_normals=normals), static=True)
    for kind, strips in layers.lane_strips(city.lanes).items():
        name = {"road": "roads", "sidewalk": "sidewalks", "crossing": "crossings"}.get(kind, kind)
        width = 0.6 if kind == "road" else 0.35
        rec.log(f"world/city/{name}", rr.LineStrips3D(strips, radii=width, colors=layers.LANE_COLORS.get(kind)),
                static=True)


def _times(rr: Any, t: np.ndarray) -> Any:
    return rr.TimeColumn(TIMELINE, duration=np.asarray(t, dtype=np.float64))


def _log_users(rr: Any, rec: Any, ep: Episode) -> None:
    h = ep.user_height_m
    t = np.array([f.t_s for f in ep.frames])
    for code, name in layers.CLASS_NAMES.items():
        pos, col, rad, lengths = [], [], [], []
        for f in ep.frames:
            sel = f.user_class == code
            xy = f.xy[sel]
            pos.append(np.column_stack([xy, np.full(len(xy), h, dtype=np.float32)]))
            col.append(layers.user_colors(f.user_class[sel], f.kind[sel]))
            rad.append(layers.user_radii(f.kind[sel]))
            lengths.append(len(xy))
        if not sum(lengths):
            continue
        cols = rr.Points3D.columns(positions=np.concatenate(pos), colors=np.concatenate(col),
                                   radii=np.concatenate(rad)).partition(lengths)
        rec.send_columns(f"world/users/{name}", indexes=[_times(rr, t)], columns=cols)


def _log_uavs(rr: Any, rec: Any, ep: Episode) -> None:
    m = ep.uav_count
    t = np.array([f.t_s for f in ep.frames])
    poses = np.stack([f.uavs for f in ep.frames]).astype(np.float32)  # (F, m, 3)
    labels = [f"UAV {j}" for j in range(m)]
    rec.log("world/uavs", rr.Points3D.from_fields(colors=layers.UAV_COLOR, radii=UAV_RADIUS_M,
                                                  labels=labels, show_labels=True), static=True)
    rec.send_columns("world/uavs", indexes=[_times(rr, t)],
                     columns=rr.Points3D.columns(positions=poses.reshape(-1, 3)).partition([m] * len(t)))
    # trails: each frame shows the last TRAIL_S seconds of every UAV (subsampled to <= 60 points)
    keep = max(1, int(round(TRAIL_S / ep.dt_s)))
    strips, lengths = [], []
    for i in range(len(t)):
        lo = max(0, i - keep)
        idx = np.unique(np.linspace(lo, i, min(60, i - lo + 1)).astype(int))
        if len(idx) < 2:
            idx = np.array([i, i])
        for j in range(m):
            strips.append(poses[idx, j])
        lengths.append(m)
    rec.log("world/uavs/trails", rr.LineStrips3D.from_fields(colors=(255, 200, 0, 160), radii=1.0), static=True)
    rec.send_columns("world/uavs/trails", indexes=[_times(rr, t)],
                     columns=rr.LineStrips3D.columns(strips=strips).partition(lengths))


def _log_links(rr: Any, rec: Any, ep: Episode) -> None:
    h = ep.user_height_m
    t = np.array([f.t_s for f in ep.frames])
    for name, want, rgb in (("los", True, layers.LOS_COLOR), ("nlos", False, layers.NLOS_COLOR)):
        segs, lengths = [], []
        for f in ep.frames:
            sel = (f.serving >= 0) & (f.los == want)
            a = np.column_stack([f.xy[sel], np.full(int(sel.sum()), h, dtype=np.float32)])
            b = f.uavs[f.serving[sel]].astype(np.float32)
            segs.append(np.stack([a, b], axis=1))
            lengths.append(int(sel.sum()))
        if not sum(lengths):
            continue
        rec.log(f"world/links/{name}", rr.LineStrips3D.from_fields(colors=(*rgb, 170), radii=0.3), static=True)
        rec.send_columns(f"world/links/{name}", indexes=[_times(rr, t)],
                         columns=rr.LineStrips3D.columns(strips=np.concatenate(segs)).partition(lengths))


def _log_coverage(rr: Any, rec: Any, ep: Episode) -> None:
    if not ep.checks:
        return
    h = ep.user_height_m
    t = np.array([c.t_s for c in ep.checks])
    rings, ring_col, labels, ring_len = [], [], [], []
    samp: dict[bool, tuple[list, list]] = {True: ([], []), False: ([], [])}
    for c in ep.checks:
        rings.append(layers.circles(c.center, c.radius, h + 0.3))
        ring_col.append(np.where(c.q_u[:, None], [[40, 200, 90]], [[255, 140, 0]]).astype(np.uint8))
        labels.extend(f"P_f={p:.3f}" for p in c.p_fail)
        ring_len.append(len(c.users))
        for want, (pts, lens) in samp.items():
            sel = (c.samples_los == want) & c.inside
            xy = c.samples[sel]
            pts.append(np.column_stack([xy, np.full(len(xy), h, dtype=np.float32)]))
            lens.append(len(xy))
    rec.log("world/coverage/regions", rr.LineStrips3D.from_fields(radii=0.5, show_labels=True), static=True)
    if sum(ring_len):
        rec.send_columns("world/coverage/regions", indexes=[_times(rr, t)],
                         columns=rr.LineStrips3D.columns(strips=np.concatenate(rings), colors=np.concatenate(ring_col),
                                                         labels=labels).partition(ring_len))
    for want, (pts, lens) in samp.items():
        name = "los" if want else "nlos"
        rgb = layers.LOS_COLOR if want else layers.NLOS_COLOR
        rec.log(f"world/coverage/samples/{name}", rr.Points3D.from_fields(colors=rgb, radii=SAMPLE_RADIUS_M),
                static=True)
        if sum(lens):
            rec.send_columns(f"world/coverage/samples/{name}", indexes=[_times(rr, t)],
                             columns=rr.Points3D.columns(positions=np.concatenate(pts)).partition(lens))


def _log_metrics(rr: Any, rec: Any, ep: Episode) -> None:
    t = np.asarray(ep.metric_times, dtype=np.float64)
    for name, values in ep.metrics.items():
        if len(values) != len(t) or not len(t):
            continue
        path = _METRIC_PATHS.get(name, f"metrics/{name}")
        rec.log(path, rr.SeriesLines(names=name), static=True)
        rec.send_columns(path, indexes=[_times(rr, t)],
                         columns=rr.Scalars.columns(scalars=np.asarray(values, dtype=np.float64)))
