"""``twin bench los``: LoS throughput and agreement on a scenario's city and users.

Segments run from real user positions (the TrajectoryStore, at user height) to random UAV poses
(altitudes in [h_min, h_max], outside buildings) within range, until there are ``rays`` of them.
Measured on the same segments: the Embree engine (threaded), one raw single-thread embreex
OCCLUDED call (the floor), trimesh's ``intersects_any`` (whole rays, on a subsample), trimesh's
``ray_triangle`` engine (needs rtree; a small subsample), and the exact shadow engine.
"""

from __future__ import annotations

import os
import time
from types import SimpleNamespace
from typing import Any

import numpy as np
import shapely

from twin.radio.embree import EmbreeLos
from twin.radio.embreex_tracer import CHUNK, EmbreexTracer
from twin.radio.shadows import ShadowLos


def _settings(scenario: Any) -> tuple[float, float, float, float]:
    """(range_m, user_height_m, h_min, h_max) from the scenario config, or the paper's values."""
    cfg = getattr(scenario, "config", None)
    radio = getattr(cfg, "radio", None)
    uavs = getattr(cfg, "uavs", None)
    return (float(getattr(radio, "range_m", 300.0)), float(getattr(radio, "user_height_m", 1.5)),
            float(getattr(uavs, "altitude_min_m", 22.0)), float(getattr(uavs, "altitude_max_m", 150.0)))


def _user_points(traffic: Any, user_height: float, rng: np.random.Generator, steps: int = 50) -> np.ndarray:
    """(k, 3) positions of the users present at up to ``steps`` recorded steps [m]."""
    present = traffic.present  # (T, U) bool, dense or a store's view
    rows = np.flatnonzero([present[t].any() for t in range(len(present))])
    rows = rng.choice(rows, size=min(steps, len(rows)), replace=False) if len(rows) else rows
    xy = np.concatenate([np.asarray(traffic.xy[t][present[t]], dtype=np.float64) for t in rows]) if len(rows) \
        else np.zeros((0, 2))
    return np.c_[xy, np.full(len(xy), user_height)]


def make_segments(scenario: Any, rays: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray, list]:
    """(points (n, 3), uavs (n, 3), poses) with n >= ``rays``: users to UAVs within range."""
    rng = np.random.default_rng(seed)
    city = scenario.city
    rng_m, zu, hmin, hmax = _settings(scenario)
    users = _user_points(scenario.traffic, zu, rng)
    if len(users) == 0:
        raise ValueError("the traffic store has no users")
    xmin, ymin, xmax, ymax = city.bounds
    tree = shapely.STRtree(city.footprints) if len(city.footprints) else None
    heights = np.asarray(city.heights)
    pts, uvs, poses, total = [], [], [], 0
    while total < rays:
        uav = np.array([rng.uniform(xmin, xmax), rng.uniform(ymin, ymax), rng.uniform(hmin, hmax)])
        if tree is not None:
            hit = tree.query(shapely.Point(uav[:2]), predicate="intersects")
            if len(hit) and heights[hit].max() >= uav[2]:
                continue  # inside a building: not a pose a planner would fly
        near = users[np.linalg.norm(users - uav, axis=1) <= rng_m]
        if len(near) == 0:
            continue
        pts.append(near)
        uvs.append(np.broadcast_to(uav, near.shape))
        poses.append((uav, near))
        total += len(near)
    return np.concatenate(pts), np.concatenate(uvs), poses


def _culled_share(engine: EmbreeLos, points: np.ndarray, uavs: np.ndarray) -> float:
    """The fraction of segments that the engine proves blocked without tracing them."""
    before_c, before_t = engine.culled, engine.traced
    engine.visible_segments(points, uavs)
    return (engine.culled - before_c) / max(engine.traced - before_t, 1)


def prepare_rays(engine: EmbreeLos, points: np.ndarray, uavs: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The float32 rays that embreex traces for segments ``points`` (n, 3) -> ``uavs``
    ((n, 3) or (3,)) [m] on ``engine``'s scene: (origins (n, 3), directions (n, 3), tfar (n,)),
    scene frame.

    Each ray starts at the UAV and runs along point - UAV (not normalised) up to
    ``tfar = 1 - eps/length``, i.e. it stops ``eps_m`` short of the point; segments shorter
    than ``eps_m`` get tfar = 0 (clear).
    """
    p = np.asarray(points, dtype=np.float64)
    q = np.broadcast_to(np.asarray(uavs, dtype=np.float64), p.shape)
    n = len(p)
    o, d, t = np.empty((n, 3), np.float32), np.empty((n, 3), np.float32), np.empty(n, np.float32)
    tr = EmbreexTracer(engine.embreex_scene, engine.origin, engine.eps_m, None)
    for a in range(0, n, CHUNK):
        b = min(a + CHUNK, n)
        k = tr.prepare(p[a:b], q[a:b])
        o[a:b], d[a:b], t[a:b] = tr.oc[:, :k].T, tr.dc[:, :k].T, tr.t[:k]
    return o, d, t


def occluded_raw(engine: EmbreeLos, origins: np.ndarray, directions: np.ndarray, tfar: np.ndarray) -> np.ndarray:
    """One single-threaded embreex OCCLUDED call on rays from :func:`prepare_rays`: the floor
    that the engine's ``visible`` stands on. Returns (n,) bool blocked."""
    scene = engine.embreex_scene
    if scene is None:
        return np.zeros(len(origins), dtype=bool)
    return scene.run(origins, directions, dists=tfar, query="OCCLUDED") == 0


def _rate(fn: Any, n: int, repeat: int = 3) -> tuple[float, Any]:
    """(best Mrays/s over ``repeat`` runs, the last result)."""
    best, out = np.inf, None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return n / best / 1e6, out


def run(scenario: Any, json: bool = True, *, quick: bool = False, seed: int = 0, rays: int | None = None,
        **_: Any) -> dict:
    """Benchmark the LoS engines on ``scenario`` (anything with ``.city`` and ``.traffic``).

    Returns a JSON-able dict (``rays``, ``engine_mrays_s``, ``embree_raw_mrays_s``,
    ``ratio_vs_raw``, ``threads``, ``agreement`` and more); with ``json=False`` also ``report``,
    a human-readable summary. ``quick``: 1e5 rays instead of 1e6 (smoke tests).
    """
    rays = rays if rays is not None else (100_000 if quick else 1_000_000)
    city = scenario.city
    points, uavs, poses = make_segments(scenario, rays, seed)
    n = len(points)
    engine = EmbreeLos(city.mesh)
    exact = ShadowLos(city.footprints, city.heights, city.bounds)
    res: dict[str, Any] = {"rays": int(n), "threads": engine.threads, "poses": len(poses)}

    engine.visible_segments(points[:50_000], uavs[:50_000])  # compile the kernel, start the threads
    res["loadavg_1m"] = os.getloadavg()[0] if hasattr(os, "getloadavg") else None
    res["engine_mrays_s"], vis = _rate(lambda: engine.visible_segments(points, uavs), n)
    o, d, t = prepare_rays(engine, points, uavs)
    res["embree_raw_mrays_s"], raw_blocked = _rate(lambda: occluded_raw(engine, o, d, t), n)
    res["ratio_vs_raw"] = res["engine_mrays_s"] / res["embree_raw_mrays_s"]
    res["agreement_raw"] = float(np.mean(vis == ~raw_blocked))
    # where the engine's time goes: one lane, and the share of rays culled before tracing
    one = EmbreeLos(city.mesh, threads=1)
    res["engine_1lane_mrays_s"], _ = _rate(lambda: one.visible_segments(points, uavs), n)
    res["culled_share"] = _culled_share(one, points, uavs)
    res["kernel"] = engine.kernel  # "direct" (compiled loop over Embree's C API) or "embreex"
    fallback = EmbreeLos(city.mesh, threads=1, direct=False)
    res["embreex_engine_1lane_mrays_s"], _ = _rate(lambda: fallback.visible_segments(points, uavs), n, repeat=2)

    # one user's 100 samples in a 15 m disc around a user, to its UAV
    rng = np.random.default_rng(seed + 1)
    uav, near = poses[0]
    r, a = 15.0 * np.sqrt(rng.uniform(size=100)), rng.uniform(0, 2 * np.pi, 100)
    batch = np.c_[near[0, :2] + np.c_[r * np.cos(a), r * np.sin(a)], np.full(100, near[0, 2])]
    for _ in range(200):
        engine.visible(batch, uav)
    times = []
    for _ in range(2000):
        t0 = time.perf_counter()
        engine.visible(batch, uav)
        times.append(time.perf_counter() - t0)
    res["batch100_us"] = float(np.median(times) * 1e6)

    # trimesh's whole-ray closest-hit query (reports buildings behind the UAV as blockers)
    sub = rng.choice(n, size=min(n, 100_000), replace=False)
    try:
        direc = uavs[sub] - points[sub]
        mr, any_hit = _rate(lambda: city.mesh.ray.intersects_any(points[sub], direc), len(sub), repeat=1)
        res["trimesh_intersects_any_mrays_s"] = mr
        res["trimesh_intersects_any_agreement"] = float(np.mean(vis[sub] == ~any_hit))
    except Exception as exc:  # noqa: BLE001 - an optional comparison: never fail the benchmark over it
        res["trimesh_intersects_any_mrays_s"] = None
        res["trimesh_intersects_any_error"] = f"{type(exc).__name__}: {exc}"
    try:
        from trimesh.ray.ray_triangle import RayMeshIntersector

        small = sub[:2000]
        tri = RayMeshIntersector(city.mesh)
        mr, _ = _rate(lambda: tri.intersects_any(points[small], uavs[small] - points[small]), len(small), repeat=1)
        res["trimesh_ray_triangle_mrays_s"] = mr
    except Exception as exc:  # noqa: BLE001 - needs the optional rtree package
        res["trimesh_ray_triangle_mrays_s"] = None
        res["trimesh_ray_triangle_error"] = f"{type(exc).__name__}: {exc}"

    # the exact engine: shadows per pose, then point lookups; agreement with Embree
    k = min(len(poses), 40)
    exact.prepare(poses[-1][0] + np.array([0.0, 0.0, 1e-3]), float(poses[-1][1][0, 2]))  # warm-up
    build, fractions = [], []
    ex_rows = 0
    t_exact = 0.0
    agree = 0
    for uav, near in poses[:k]:
        t0 = time.perf_counter()
        exact.prepare(uav, float(near[0, 2]))
        build.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        ev = exact.visible(near, uav)
        t_exact += time.perf_counter() - t0
        agree += int(np.sum(ev == engine.visible(near, uav)))
        ex_rows += len(near)
        for c in near[:25]:
            disc = shapely.Point(c[:2]).buffer(15.0, quad_segs=16)
            t0 = time.perf_counter()
            exact.nlos_fraction(disc, uav, float(c[2]))
            fractions.append(time.perf_counter() - t0)
    res["exact_rays"] = ex_rows
    res["exact_mrays_s"] = ex_rows / max(t_exact + sum(build), 1e-12) / 1e6
    res["exact_lookup_mrays_s"] = ex_rows / max(t_exact, 1e-12) / 1e6
    res["shadow_build_ms_median"] = float(np.median(build) * 1e3)
    res["shadow_build_ms_p95"] = float(np.percentile(build, 95) * 1e3)
    res["shadow_build_ms_max"] = float(np.max(build) * 1e3)
    res["nlos_fraction_disc15_us"] = float(np.median(fractions) * 1e6)
    res["agreement"] = agree / max(ex_rows, 1)
    res["visible_share"] = float(np.mean(vis))
    res["loadavg_1m_end"] = os.getloadavg()[0] if hasattr(os, "getloadavg") else None
    engine.close()
    if not json:
        res["report"] = format_report(res)
    return res


def format_report(res: dict) -> str:
    """A few human-readable lines for the CLI."""
    def f(key: str, fmt: str = "{:.2f}") -> str:
        v = res.get(key)
        return "n/a" if v is None else fmt.format(v)

    return "\n".join([
        f"rays {res['rays']:,} from {res['poses']} UAV poses; {f('visible_share', '{:.1%}')} clear",
        f"embree engine   {f('engine_mrays_s')} Mrays/s on {res['threads']} threads "
        f"({f('ratio_vs_raw')}x raw single-thread embreex {f('embree_raw_mrays_s')} Mrays/s)",
        f"                kernel {res.get('kernel')}; one thread {f('engine_1lane_mrays_s')} Mrays/s "
        f"(embreex calls, one thread: {f('embreex_engine_1lane_mrays_s')}); {f('culled_share', '{:.1%}')} of rays proven "
        f"blocked before tracing; load average {f('loadavg_1m')} -> {f('loadavg_1m_end')}",
        f"100-ray batch   {f('batch100_us', '{:.1f}')} us (median)",
        f"intersects_any  {f('trimesh_intersects_any_mrays_s')} Mrays/s, agrees on "
        f"{f('trimesh_intersects_any_agreement', '{:.2%}')} (whole rays: blocks behind the UAV)",
        f"ray_triangle    {f('trimesh_ray_triangle_mrays_s', '{:.4f}')} Mrays/s",
        f"exact shadows   {f('exact_mrays_s', '{:.3f}')} Mrays/s incl. shadows "
        f"({f('exact_lookup_mrays_s', '{:.3f}')} lookups only); shadows {f('shadow_build_ms_median')} ms median, "
        f"{f('shadow_build_ms_p95')} ms p95, {f('shadow_build_ms_max')} ms max; 15 m disc NLoS fraction {f('nlos_fraction_disc15_us', '{:.0f}')} us",
        f"agreement embree vs exact {f('agreement', '{:.5%}')}, vs raw embreex {f('agreement_raw', '{:.5%}')}",
    ])


def synthetic_scenario(blocks: int = 16, size_m: float = 1500.0, users: int = 2000, steps: int = 5,
                       seed: int = 0) -> Any:
    """A stand-in scenario (``.city``, ``.traffic``) for development: ``blocks`` x ``blocks`` box
    buildings over ``size_m``, heights 20-80 m, users on the streets between them."""
    import trimesh

    rng = np.random.default_rng(seed)
    block = size_m / blocks
    fps, hs = [], []
    for i in range(blocks):
        for j in range(blocks):
            x0, y0 = i * block + 15.0, j * block + 15.0
            w, d = rng.uniform(0.4 * block, block - 30.0, 2)
            fps.append(shapely.box(x0, y0, x0 + w, y0 + d))
            hs.append(rng.uniform(20.0, 80.0))
    heights = np.array(hs)
    mesh = trimesh.util.concatenate([trimesh.creation.extrude_polygon(p, h) for p, h in zip(fps, heights)])
    # users on the 15 m street margin of each block: x or y within the first 12 m of a block
    xy = rng.uniform(0, size_m, (steps, users, 2))
    lane = rng.integers(0, 2, (steps, users))
    off = np.floor(xy / block) * block + rng.uniform(1.0, 12.0, (steps, users, 2))
    xy[lane == 0, 0] = off[lane == 0, 0]
    xy[lane == 1, 1] = off[lane == 1, 1]
    city = SimpleNamespace(bounds=(0.0, 0.0, size_m, size_m), footprints=fps, heights=heights, mesh=mesh)
    traffic = SimpleNamespace(xy=xy.astype(np.float32), present=np.ones((steps, users), dtype=bool))
    return SimpleNamespace(city=city, traffic=traffic, config=None)
