"""Geometry and colours shared by the recorder and the viewer (numpy only)."""

from __future__ import annotations

from typing import Any

import numpy as np

# RGB per (class, kind): class -1 none, 0 URLLC, 1 eMBB; kind 0 pedestrian, 1 vehicle. Saturated
# and far apart in hue (magenta / cyan), so that the classes read against the grey city
CLASS_NAMES = {0: "urllc", 1: "embb", -1: "other"}
USER_COLORS = {
    (0, 0): (255, 70, 215), (0, 1): (215, 40, 185),
    (1, 0): (40, 205, 255), (1, 1): (20, 140, 230),
    (-1, 0): (150, 150, 150), (-1, 1): (115, 115, 115),
}
USER_RADIUS_M = {0: 2.0, 1: 3.0}  # pedestrian, vehicle
UAV_COLOR = (255, 105, 0)
LOS_COLOR = (70, 235, 120)
NLOS_COLOR = (190, 50, 45)
VERIFIED_COLOR = (70, 235, 120)  # a URLLC user's mobility disc that the coverage check verified (P_f < eps)
UNVERIFIED_COLOR = (255, 150, 0)  # ... and one it did not
LANE_COLORS = {"road": (92, 96, 108), "sidewalk": (140, 134, 118), "crossing": (190, 190, 190),
               "walkingarea": (140, 134, 118)}
GROUND_COLOR = (40, 43, 50)

# building heights: a muted slate ramp, dark and low to light and tall, so the city stays a
# backdrop and the users, UAVs and links are what the eye finds first
_RAMP = np.array([[50, 56, 70], [64, 74, 92], [80, 92, 114], [98, 112, 136], [120, 134, 158]], dtype=np.float64)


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


def discs(center: np.ndarray, radius: np.ndarray, z_m: float, n: int = 24) -> tuple[np.ndarray, np.ndarray]:
    """Filled discs as one triangle mesh: vertices (u (n + 1), 3) float32 and faces (u n, 3) uint32
    (a fan of ``n`` triangles around each centre)."""
    c = np.asarray(center, dtype=np.float64).reshape(-1, 2)
    u = len(c)
    if not u:
        return np.zeros((0, 3), np.float32), np.zeros((0, 3), np.uint32)
    rim = circles(c, radius, z_m, n)[:, :-1]  # (u, n, 3)
    mid = np.column_stack([c, np.full(u, z_m)]).astype(np.float32)[:, None]
    verts = np.concatenate([mid, rim], axis=1).reshape(-1, 3)
    k = np.arange(n)
    fan = np.stack([np.zeros(n, np.int64), 1 + k, 1 + (k + 1) % n], axis=1)  # (n, 3), counter-clockwise
    faces = (fan[None] + (n + 1) * np.arange(u)[:, None, None]).reshape(-1, 3)
    return verts.astype(np.float32), faces.astype(np.uint32)


def camera_for(points: np.ndarray, *, azimuth_deg: float = -70.0, elevation_deg: float = 52.0,
               fov_deg: float = 50.0, margin: float = 1.1, pan_right: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """An oblique camera that frames ``points`` (k, 3) [m]: (position, look_at).

    It looks at the centre of the points' bounding box from ``azimuth_deg`` (from +x, counter-
    clockwise) and ``elevation_deg`` above the horizon (steep enough to see into street canyons),
    from the distance at which the box's larger half-side (times ``margin``) fills the vertical
    field of view ``fov_deg``; ``pan_right`` moves camera and target to the right by that share of
    the half-side (the action then sits left of the picture's centre).
    """
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    lo, hi = p.min(axis=0), p.max(axis=0)
    look = 0.5 * (lo + hi)
    look[2] = lo[2] + 0.25 * (hi[2] - lo[2])
    radius = max(0.5 * float((hi - lo).max()), 50.0) * margin
    dist = radius / np.sin(np.radians(0.5 * fov_deg))
    az, el = np.radians(azimuth_deg), np.radians(elevation_deg)
    view = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    right = np.array([-np.sin(az), np.cos(az), 0.0])  # the screen's right seen from the camera
    look = look + pan_right * radius * right
    return look + dist * view, look


def legend_html() -> str:
    """The viewer's colour key as a small HTML block (a coloured mark and a word per layer)."""
    def mark(rgb: tuple[int, int, int], glyph: str = "&#9679;") -> str:
        return f'<span style="color:rgb{tuple(rgb)};font-size:1.3em">{glyph}</span>'

    items = [(mark(USER_COLORS[(0, 0)]), "URLLC user"), (mark(USER_COLORS[(1, 0)]), "eMBB user"),
             (mark(UAV_COLOR), "UAV"), (mark(LOS_COLOR, "&#9644;"), "LoS link"),
             (mark(NLOS_COLOR, "&#9644;"), "NLoS link"), (mark(VERIFIED_COLOR), "disc verified"),
             (mark(UNVERIFIED_COLOR), "disc not verified")]
    cells = "".join(f'<span style="white-space:nowrap;margin-right:0.9em">{m} {w}</span> ' for m, w in items)
    return f'<div style="font-size:0.85em;line-height:1.6">{cells}</div>'
