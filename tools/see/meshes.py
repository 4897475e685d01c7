"""Meshes MuJoCo cannot read (COLLADA .dae, most often), handed over as the triangles
Pinocchio itself loaded.

Pinocchio's URDF geometry reader (through coal and assimp) loads every mesh format a URDF
uses, applies the `<mesh scale>` and keeps the result as a triangle soup (`BVHModel`:
`vertices()`, `tri_indices(k)`). MuJoCo reads STL, OBJ and MSH only. Writing Pinocchio's
triangles as a binary STL gives MuJoCo exactly the surface Pinocchio places: the same
vertices in the same frame (the geometry object's frame, `GeometryObject.placement`), so
the MJCF geom goes at that placement with scale 1 — the scale is already in the vertices.

Files are content-addressed, `cache_root()/meshes/<sha256 of the STL>[:16].stl`, written
once and atomically, so every run, process and test shares them and nothing is rebuilt.
Binary STL stores float32: a vertex moves by at most one float32 rounding, ~6e-8 relative.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
from pathlib import Path

import numpy as np

# Binary STL (3D Systems' stereolithography format): 80-byte header, uint32 triangle count,
# then per triangle a normal, three vertices and a 2-byte attribute, all little-endian.
_STL_TRIANGLE = np.dtype([("normal", "<f4", 3), ("vertices", "<f4", (3, 3)), ("attribute", "<u2")])
_HEADER = b"tankctl: triangles of a mesh as loaded by Pinocchio".ljust(80, b" ")


def triangles(geometry) -> tuple[np.ndarray, np.ndarray] | None:
    """(vertices n x 3 [m, geometry frame], triangle indices t x 3) of a Pinocchio/coal mesh
    geometry, None if it holds no triangles (a primitive, a point cloud, an empty mesh)."""
    if not hasattr(geometry, "vertices") or not hasattr(geometry, "tri_indices"):
        return None
    n_tris = int(geometry.num_tris)
    if n_tris == 0 or int(geometry.num_vertices) == 0:
        return None
    vertices = np.array(geometry.vertices(), dtype=float).reshape(-1, 3)
    faces = np.empty((n_tris, 3), dtype=np.int64)
    for k in range(n_tris):
        tri = geometry.tri_indices(k)
        faces[k] = (tri[0], tri[1], tri[2])
    return vertices, faces


def stl_bytes(vertices: np.ndarray, faces: np.ndarray) -> bytes:
    """Binary STL of the triangles `faces` (indices into `vertices`); normals from the
    winding (MuJoCo recomputes them, other readers may not), zero for degenerate triangles."""
    corners = vertices[faces]  # t x 3 x 3
    normal = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    length = np.linalg.norm(normal, axis=1, keepdims=True)
    normal = np.divide(normal, length, out=np.zeros_like(normal), where=length > 0)
    records = np.zeros(len(faces), dtype=_STL_TRIANGLE)
    records["normal"] = normal
    records["vertices"] = corners
    return _HEADER + np.uint32(len(faces)).astype("<u4").tobytes() + records.tobytes()


def cached_stl(geometry, root: Path | None = None) -> Path | None:
    """Path of a binary STL holding `geometry`'s triangles (see the module docstring), None
    if it has none or the cache cannot be written (the link then falls back like any
    geometry MuJoCo cannot draw)."""
    tris = triangles(geometry)
    if tris is None:
        return None
    data = stl_bytes(*tris)
    if root is None:
        from tankctl.bridge.build import cache_root

        root = cache_root() / "meshes"
    path = root / f"{hashlib.sha256(data).hexdigest()[:16]}.stl"
    if path.is_file() and path.stat().st_size == len(data):
        return path
    tmp = None
    try:
        root.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=root, suffix=".tmp")
        with os.fdopen(fd, "wb") as out:
            out.write(data)
        os.chmod(tmp, 0o644)  # mkstemp's 0600 would hide the file from other users of a shared cache
        os.replace(tmp, path)  # another process writing the same file writes the same bytes
        return path
    except OSError:  # a read-only or full cache
        if tmp is not None and os.path.exists(tmp):
            os.unlink(tmp)
        return None
