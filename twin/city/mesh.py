"""Extruding footprints into one triangle mesh (metres, z up, ground at z = 0)."""

from __future__ import annotations

import numpy as np
import trimesh
from shapely.geometry import Polygon


def extrude(footprints: list[Polygon], heights: np.ndarray) -> trimesh.Trimesh:
    """All buildings as one mesh; face_attributes['building'] maps each face to its footprint index."""
    if not footprints:
        return trimesh.Trimesh(vertices=np.zeros((0, 3)), faces=np.zeros((0, 3), dtype=np.int64), process=False)
    verts, faces, owner = [], [], []
    offset = 0
    for i, (poly, h) in enumerate(zip(footprints, heights)):
        m = trimesh.creation.extrude_polygon(poly, float(h))
        verts.append(m.vertices)
        faces.append(m.faces + offset)
        owner.append(np.full(len(m.faces), i, dtype=np.int32))
        offset += len(m.vertices)
    mesh = trimesh.Trimesh(vertices=np.vstack(verts), faces=np.vstack(faces), process=False)
    mesh.face_attributes["building"] = np.concatenate(owner)
    return mesh
