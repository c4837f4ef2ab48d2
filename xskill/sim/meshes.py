"""Triangle meshes for rendering: binary STL reading and simplification by vertex clustering.

The Franka's visual meshes hold 134k triangles, 95 % of the kitchen's, and on a software
renderer they cost half of every frame. At the paper's camera a pixel of a 128 px frame spans
about a centimetre, so detail finer than a few millimetres never reaches an image.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

STL_HEADER_BYTES = 80
STL_TRIANGLE = np.dtype([("normal", "<f4", 3), ("vertices", "<f4", (3, 3)), ("attribute", "<u2")])


def read_stl(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """A binary STL file -> (vertices (V, 3) float64, faces (F, 3) int64), coincident corners welded."""
    raw = Path(path).read_bytes()
    if len(raw) < STL_HEADER_BYTES + 4:
        raise ValueError(f"{path}: too short for a binary STL file")
    count = int(np.frombuffer(raw, np.uint32, 1, STL_HEADER_BYTES)[0])
    if len(raw) != STL_HEADER_BYTES + 4 + count * STL_TRIANGLE.itemsize:
        raise ValueError(f"{path}: not a binary STL file of {count} triangles (ASCII STL is not read)")
    corners = np.frombuffer(raw, STL_TRIANGLE, count, STL_HEADER_BYTES + 4)["vertices"].reshape(-1, 3)
    vertices, index = np.unique(corners.astype(np.float64), axis=0, return_inverse=True)
    return vertices, index.reshape(-1, 3).astype(np.int64)


def cluster_vertices(vertices: np.ndarray, faces: np.ndarray, cell: float) -> tuple[np.ndarray, np.ndarray]:
    """Simplify a mesh: every vertex in one cube of side `cell` becomes their mean; triangles that
    collapse (two corners in one cube) and duplicates go. Faces keep their winding."""
    cube = np.floor(vertices / cell).astype(np.int64)
    _, cluster, counts = np.unique(cube, axis=0, return_inverse=True, return_counts=True)
    cluster = cluster.ravel()
    merged = np.zeros((len(counts), 3))
    np.add.at(merged, cluster, vertices)
    merged /= counts[:, None]
    kept = cluster[faces]
    kept = kept[(kept[:, 0] != kept[:, 1]) & (kept[:, 1] != kept[:, 2]) & (kept[:, 0] != kept[:, 2])]
    _, first = np.unique(np.sort(kept, axis=1), axis=0, return_index=True)
    used, compact = np.unique(kept[np.sort(first)], return_inverse=True)
    return merged[used], compact.reshape(-1, 3)
