"""The City: footprints, heights, mesh and street areas, with on-disk form."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import shapely
import trimesh  # noqa: F401 - the mesh type in the dataclass
from shapely.geometry import Polygon

from twin.city.network import Lane, NetworkGeometry


@dataclass(frozen=True)
class City:
    """A built city. Metres, z up, ground at z = 0."""

    bounds: tuple[float, float, float, float]  # (xmin, ymin, xmax, ymax) [m]
    footprints: list[Polygon]  # building footprints, valid and disjoint
    heights: np.ndarray  # (m,) float64 [m]
    mesh: trimesh.Trimesh  # the extruded prisms
    walkable: shapely.Geometry  # sidewalks, crossings, walking areas
    drivable: shapely.Geometry  # car lanes and junctions
    lanes: list[Lane] = field(default_factory=list)

    @property
    def size_m(self) -> tuple[float, float]:
        return (self.bounds[2] - self.bounds[0], self.bounds[3] - self.bounds[1])

    @property
    def streets(self) -> shapely.Geometry:
        return shapely.union(self.walkable, self.drivable)

    @classmethod
    def from_parts(cls, net: NetworkGeometry, footprints: list[Polygon], heights: np.ndarray) -> City:
        from twin.city.mesh import extrude

        return cls(net.bounds, footprints, np.asarray(heights, dtype=np.float64), extrude(footprints, heights),
                   net.walkable, net.drivable, net.lanes)

    # ------------------------------------------------------------------ disk
    # No pickles on disk: geometries are WKB bytes packed into one uint8 array with offsets.
    def save(self, folder: Path) -> None:
        """buildings.npz (footprints as WKB, heights), streets.npz, city.ply."""
        fp_bytes, fp_off = _pack([shapely.to_wkb(p) for p in self.footprints])
        st_bytes, st_off = _pack([shapely.to_wkb(self.walkable), shapely.to_wkb(self.drivable)])
        shapes = [ln.shape for ln in self.lanes]
        lane_off = np.cumsum([0] + [len(s) for s in shapes]).astype(np.int64)
        np.savez_compressed(folder / "buildings.npz", footprints=fp_bytes, offsets=fp_off,
                            heights=self.heights, bounds=np.asarray(self.bounds))
        np.savez_compressed(folder / "streets.npz", areas=st_bytes, area_offsets=st_off,
                            lane_points=np.vstack(shapes) if shapes else np.zeros((0, 2)),
                            lane_offsets=lane_off,
                            lane_meta=json.dumps([[ln.id, ln.kind, ln.width_m] for ln in self.lanes]))
        self.mesh.export(folder / "city.ply")

    @classmethod
    def load(cls, folder: Path) -> City:
        b = np.load(folder / "buildings.npz")
        s = np.load(folder / "streets.npz")
        footprints = [shapely.from_wkb(w) for w in _unpack(b["footprints"], b["offsets"])]
        heights = b["heights"].astype(np.float64)
        walkable, drivable = (shapely.from_wkb(w) for w in _unpack(s["areas"], s["area_offsets"]))
        pts, off = s["lane_points"], s["lane_offsets"]
        lanes = [Lane(lid, kind, pts[off[i]:off[i + 1]].astype(np.float64), float(width))
                 for i, (lid, kind, width) in enumerate(json.loads(str(s["lane_meta"])))]
        # The mesh is re-extruded from the float64 footprints (fast) rather than read back from
        # city.ply, whose float32 vertices would disagree with the exact engine by ~1e-6 m.
        # city.ply stays in the bundle for other tools (MeshLab, Blender).
        from twin.city.mesh import extrude

        return cls(tuple(float(v) for v in b["bounds"]), footprints, heights, extrude(footprints, heights),
                   walkable, drivable, lanes)


def _pack(blobs: list[bytes]) -> tuple[np.ndarray, np.ndarray]:
    off = np.cumsum([0] + [len(b) for b in blobs]).astype(np.int64)
    return np.frombuffer(b"".join(blobs), dtype=np.uint8), off


def _unpack(data: np.ndarray, off: np.ndarray) -> list[bytes]:
    raw = data.tobytes()
    return [raw[off[i]:off[i + 1]] for i in range(len(off) - 1)]
