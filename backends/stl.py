"""Reading and writing STL triangle meshes (ASCII and binary in, ASCII out).

STL stores every triangle with its own three corner coordinates; :func:`read_stl` merges
corners that coincide (within a tolerance) into shared vertices so that a mesh read from
STL has the same connectivity as the mesh that was written.  Units are whatever the file
holds; :meth:`backends.scene.MeshWall.from_stl` applies the scale to metres.
"""

from __future__ import annotations

import os
import re
import struct

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from straw_errors import SceneError

__all__ = ["read_stl", "write_stl", "merge_vertices"]

_FLOAT = r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?"
_VERTEX_RE = re.compile(rb"vertex\s+(" + _FLOAT.encode() + rb")\s+(" + _FLOAT.encode() + rb")\s+("
                        + _FLOAT.encode() + rb")")


def merge_vertices(corners: np.ndarray, tol: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Merge coincident points into shared vertices.

    Parameters
    ----------
    corners : array of shape (n_points, 3)
        Points, e.g. the 3 corners of every triangle one after another.
    tol : float, optional
        Points closer than ``tol`` (same units as ``corners``) are one vertex; chains of
        close points are merged transitively.  Default ``1e-9`` times the diagonal of the
        bounding box (binary STL holds float32, so exact copies are the usual case).

    Returns
    -------
    vertices : array of shape (n_vertices, 3)
        One point per group (the first of the group), in order of first appearance.
    index : int array of shape (n_points,)
        Vertex index of every input point.
    """
    corners = np.asarray(corners, float).reshape(-1, 3)
    n = len(corners)
    if n == 0:
        return np.zeros((0, 3)), np.zeros(0, np.int64)
    if tol is None:
        diag = float(np.linalg.norm(corners.max(0) - corners.min(0)))
        tol = 1e-9 * diag
    if not (np.isfinite(tol) and tol >= 0):
        raise SceneError(f"The 'tol' parameter of merge_vertices must be a number >= 0. Got {tol!r} instead.")
    pairs = cKDTree(corners).query_pairs(tol, output_type="ndarray") if tol > 0 else np.zeros((0, 2), int)
    if tol == 0 or len(pairs) == 0:
        # exact duplicates only
        _, first, inverse = np.unique(corners, axis=0, return_index=True, return_inverse=True)
        labels = inverse.reshape(-1)
        rep = first
    else:
        graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
        _, labels = connected_components(graph, directed=False)
        rep = np.full(labels.max() + 1, n, np.int64)
        np.minimum.at(rep, labels, np.arange(n))
    # renumber groups by first appearance
    first_of_point = rep[labels]
    order = np.unique(first_of_point)  # sorted first indices == order of first appearance
    new_id = np.empty(n, np.int64)
    new_id[order] = np.arange(len(order))
    return corners[order].copy(), new_id[first_of_point]


def _is_binary(data: bytes) -> bool:
    if len(data) >= 84:
        n = struct.unpack_from("<I", data, 80)[0]
        if len(data) == 84 + 50 * n:
            return True
    return data.lstrip()[:5].lower() != b"solid"


def read_stl(path, tol: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Read an ASCII or binary STL file.

    The format is recognised from the content: a file whose size is ``84 + 50 n`` with
    ``n`` the triangle count in its header is binary (even when its header starts with
    ``solid``, as some exporters write), otherwise a file starting with ``solid`` is ASCII.
    Facet normals in the file are ignored; the triangle winding is kept as written.
    Triangles that collapse when their corners are merged are dropped.

    Parameters
    ----------
    path : str or path-like
    tol : float, optional
        Merge tolerance in file units (see :func:`merge_vertices`).

    Returns
    -------
    vertices : float array of shape (n_vertices, 3), file units
    triangles : int64 array of shape (n_triangles, 3)
        Vertex indices of each triangle.

    Raises
    ------
    SceneError
        The file is neither valid ASCII nor valid binary STL.
    """
    with open(os.fspath(path), "rb") as fh:
        data = fh.read()
    if _is_binary(data):
        if len(data) < 84:
            raise SceneError(f"read_stl: {os.fspath(path)!r} is not an STL file (only {len(data)} bytes; "
                             "a binary STL has an 84-byte header, an ASCII STL starts with 'solid').")
        n = struct.unpack_from("<I", data, 80)[0]
        if len(data) < 84 + 50 * n:
            raise SceneError(f"read_stl: binary STL {os.fspath(path)!r} announces {n} triangles "
                             f"({84 + 50 * n} bytes) but holds {len(data)} bytes.")
        rec = np.dtype([("normal", "<f4", 3), ("v", "<f4", (3, 3)), ("attr", "<u2")])
        tri = np.frombuffer(data, dtype=rec, count=n, offset=84)
        corners = tri["v"].astype(float).reshape(-1, 3)
    else:
        values = _VERTEX_RE.findall(data)
        if len(values) % 3 != 0:
            raise SceneError(f"read_stl: ASCII STL {os.fspath(path)!r} holds {len(values)} vertex lines, "
                             "not a multiple of 3.")
        if not values and b"facet" in data:
            raise SceneError(f"read_stl: ASCII STL {os.fspath(path)!r} has facets but no readable "
                             "'vertex x y z' lines.")
        corners = np.array(values, dtype=float).reshape(-1, 3) if values else np.zeros((0, 3))
    if not np.all(np.isfinite(corners)):
        raise SceneError(f"read_stl: {os.fspath(path)!r} holds non-finite coordinates.")
    if len(corners) == 0:
        raise SceneError(f"read_stl: {os.fspath(path)!r} holds no triangles (read as "
                         f"{'binary' if _is_binary(data) else 'ASCII'} STL).")
    verts, index = merge_vertices(corners, tol)
    tris = index.reshape(-1, 3)
    keep = (tris[:, 0] != tris[:, 1]) & (tris[:, 1] != tris[:, 2]) & (tris[:, 0] != tris[:, 2])
    return verts, tris[keep]


def write_stl(path, vertices, triangles, solid_name: str = "mesh") -> None:
    """Write a triangle mesh as ASCII STL with facet normals.

    The facet normal is the unit normal of the triangle's winding (right-hand rule,
    ``(v1 - v0) x (v2 - v0)``); degenerate triangles get a zero normal.

    Parameters
    ----------
    path : str or path-like
    vertices : array of shape (n_vertices, 3)
        Coordinates, written as they are (no unit conversion).
    triangles : int array of shape (n_triangles, 3)
    solid_name : str
        Name after ``solid``; whitespace is replaced by ``_``.
    """
    v = np.asarray(vertices, float)
    t = np.asarray(triangles)
    if v.ndim != 2 or v.shape[1] != 3:
        raise SceneError(f"The 'vertices' parameter of write_stl must have shape (n, 3). Got {v.shape} instead.")
    if t.size == 0:
        t = t.reshape(0, 3)
    if t.ndim != 2 or t.shape[1] != 3 or not np.issubdtype(t.dtype, np.integer):
        raise SceneError(f"The 'triangles' parameter of write_stl must be an int array of shape (n, 3). "
                         f"Got {t.dtype} {t.shape} instead.")
    if len(t) and (t.min() < 0 or t.max() >= len(v)):
        raise SceneError(f"The 'triangles' parameter of write_stl indexes vertices {t.min()}..{t.max()}, "
                         f"but there are {len(v)} vertices.")
    name = re.sub(r"\s+", "_", str(solid_name)) or "mesh"
    p = v[t]  # (T, 3, 3)
    nrm = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    length = np.linalg.norm(nrm, axis=1, keepdims=True)
    nrm = np.divide(nrm, length, out=np.zeros_like(nrm), where=length > 0)
    lines = [f"solid {name}"]
    for k in range(len(t)):
        n0, n1, n2 = nrm[k]
        lines.append(f"  facet normal {n0:.9e} {n1:.9e} {n2:.9e}")
        lines.append("    outer loop")
        for c in p[k]:
            lines.append(f"      vertex {c[0]:.15e} {c[1]:.15e} {c[2]:.15e}")
        lines.append("    endloop")
        lines.append("  endfacet")
    lines.append(f"endsolid {name}")
    with open(os.fspath(path), "w", encoding="ascii") as fh:
        fh.write("\n".join(lines) + "\n")
