"""Geometry and colours shared by the recorder and the viewer (numpy only)."""

from __future__ import annotations

from typing import Any

import numpy as np

# RGB per (class, kind): class -1 none, 0 URLLC, 1 eMBB; kind 0 pedestrian, 1 vehicle
CLASS_NAMES = {0: "urllc", 1: "embb", -1: "other"}
USER_COLORS = {
    (0, 0): (235, 64, 52), (0, 1): (150, 20, 20),
    (1, 0): (66, 140, 245), (1, 1): (20, 70, 170),
    (-1, 0): (175, 175, 175), (-1, 1): (115, 115, 115),
}
USER_RADIUS_M = {0: 2.0, 1: 3.0}  # pedestrian, vehicle
UAV_COLOR = (255, 200, 0)
LOS_COLOR = (40, 200, 90)
NLOS_COLOR = (230, 40, 40)
LANE_COLORS = {"road": (90, 90, 100), "sidewalk": (200, 190, 160), "crossing": (240, 240, 240),
               "walkingarea": (200, 190, 160)}
GROUND_COLOR = (48, 52, 58)

# a perceptual ramp (viridis anchors) for building heights
_RAMP = np.array([[68, 1, 84], [59, 82, 139], [33, 145, 140], [94, 201, 98], [253, 231, 37]], dtype=np.float64)


def ramp(values: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """(n, 3) uint8 colours of ``values`` on the height ramp over [lo, hi]."""
    v = np.asarray(values, dtype=np.float64)
    x = np.clip((v - lo) / max(hi - lo, 1e-9), 0.0, 1.0) * (len(_RAMP) - 1)
    i = np.minimum(x.astype(int), len(_RAMP) - 2)
    f = (x - i)[:, None]
    return ((1 - f) * _RAMP[i] + f * _RAMP[i + 1]).round().astype(np.uint8)


def user_colors(user_class: np.ndarray, kind: np.ndarray) -> np.ndarray:
    """(n, 3) uint8 colour of each user by class and kind."""
    table = np.zeros((3, 2, 3), dtype=np.uint8)
    for (c, k), rgb in USER_COLORS.items():
        table[c + 1, k] = rgb
    return table[np.asarray(user_class, dtype=np.int64) + 1, np.asarray(kind, dtype=np.int64)]


def user_radii(kind: np.ndarray) -> np.ndarray:
    """(n,) float32 marker radius [m] by kind."""
    return np.where(np.asarray(kind) == 1, USER_RADIUS_M[1], USER_RADIUS_M[0]).astype(np.float32)


def building_soup(mesh: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The city mesh as an unshared triangle soup coloured by building height.

    Every face of a prism touches its roof, so a face's highest vertex is its building's height.
    Returns vertices (3f, 3) float32 [m], faces (f, 3) uint32, vertex colours (3f, 3) uint8 and
    vertex normals (3f, 3) float32 (flat shading).
    """
    faces = np.asarray(mesh.faces, dtype=np.int64)
    if not len(faces):
        z = np.zeros((0, 3), dtype=np.float32)
        return z, np.zeros((0, 3), dtype=np.uint32), np.zeros((0, 3), dtype=np.uint8), z
    tri = np.asarray(mesh.vertices, dtype=np.float64)[faces]  # (f, 3, 3)
    top = tri[:, :, 2].max(axis=1)
    colors = np.repeat(ramp(top, 0.0, float(top.max())), 3, axis=0)
    normals = np.repeat(np.asarray(mesh.face_normals, dtype=np.float32), 3, axis=0)
    verts = tri.reshape(-1, 3).astype(np.float32)
    return verts, np.arange(len(verts), dtype=np.uint32).reshape(-1, 3), colors, normals


def lane_strips(lanes: list[Any], z_m: float = 0.2) -> dict[str, list[np.ndarray]]:
    """Lane centre lines grouped by kind: {'road'|'sidewalk'|'crossing': [(k, 3) float32]}."""
    out: dict[str, list[np.ndarray]] = {}
    for ln in lanes:
        kind = "sidewalk" if ln.kind == "walkingarea" else ln.kind
        pts = np.asarray(ln.shape, dtype=np.float32)
        if len(pts) >= 2:
            out.setdefault(kind, []).append(np.column_stack([pts, np.full(len(pts), z_m, dtype=np.float32)]))
    return out


def strips_to_segments(strips: list[np.ndarray]) -> np.ndarray:
    """Polylines as (s, 2, 3) float32 segments (what viser's line segments take)."""
    segs = [np.stack([s[:-1], s[1:]], axis=1) for s in strips if len(s) >= 2]
    return np.concatenate(segs).astype(np.float32) if segs else np.zeros((0, 2, 3), dtype=np.float32)


def circles(center: np.ndarray, radius: np.ndarray, z_m: float, n: int = 32) -> np.ndarray:
    """(u, n + 1, 3) float32 closed circles around ``center`` (u, 2) with ``radius`` (u,) [m]."""
    th = np.linspace(0.0, 2.0 * np.pi, n + 1)
    c = np.asarray(center, dtype=np.float64)
    r = np.asarray(radius, dtype=np.float64)[:, None]
    x = c[:, None, 0] + r * np.cos(th)[None]
    y = c[:, None, 1] + r * np.sin(th)[None]
    return np.stack([x, y, np.full_like(x, z_m)], axis=-1).astype(np.float32)


def ground_quad(bounds: tuple[float, float, float, float], margin_m: float = 30.0) -> tuple[np.ndarray, np.ndarray]:
    """A ground rectangle under the city: vertices (4, 3) float32 and faces (2, 3) uint32."""
    x0, y0, x1, y1 = bounds
    x0, y0, x1, y1 = x0 - margin_m, y0 - margin_m, x1 + margin_m, y1 + margin_m
    v = np.array([[x0, y0, 0], [x1, y0, 0], [x1, y1, 0], [x0, y1, 0]], dtype=np.float32)
    return v, np.array([[0, 1, 2], [0, 2, 3]], dtype=np.uint32)
