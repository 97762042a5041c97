"""ParaView-readable output of a run: particles and walls, one file per frame, plus time
collections.

Two file formats, both plain ASCII written with numpy (no VTK library needed):

``file_format="vtp"`` (default)
    VTK XML PolyData files ``particles_00000.vtp``, ``walls_00000.vtp`` and the ParaView
    collections ``particles.pvd`` and ``walls.pvd`` giving each file's time.  Open a
    ``.pvd`` in ParaView to get the animation with real times.
``file_format="vtk"``
    Legacy VTK PolyData files ``particles_00000.vtk``, ``walls_00000.vtk`` (readable by
    any VTK tool) and the collections ``particles.vtk.series`` and ``walls.vtk.series``
    (ParaView >= 5.5 file-series JSON giving each file's time).  ParaView's ``.pvd`` reader
    only accepts XML files, so no ``.pvd`` is written in this mode.

Fields.  Particle files: one vertex per sphere, point data ``radius`` and ``diameter`` (m),
``body_id`` (index of the owning body in the run's body order) and ``velocity`` (m/s, the
velocity of the body's centre of mass).  Show them in ParaView with the *Glyph* filter,
glyph type Sphere, scale array ``diameter``, scale factor 1.  Wall files: the triangles of
all walls, cell data ``wall_id``; ``wall_ids.csv`` in the directory maps ids to names (scene
wall order, other names numbered after them in order of appearance).  The collections are
rewritten after every frame, so a run that stops early still leaves a readable series.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Literal, Sequence

import numpy as np

from straw_errors import SceneError

from .scene import Scene

__all__ = ["VtkSeriesWriter", "read_vtk_polydata"]


def _fmt(a: np.ndarray, per_line: int) -> str:
    a = np.asarray(a)
    if a.size == 0:
        return ""
    if np.issubdtype(a.dtype, np.integer):
        vals = [str(int(x)) for x in a.ravel()]
    else:
        vals = [f"{float(x):.9g}" for x in a.ravel()]
    return "\n".join(" ".join(vals[k:k + per_line]) for k in range(0, len(vals), per_line))


class VtkSeriesWriter:
    """Writes one particles file and one walls file per frame, and the time collections.

    Parameters
    ----------
    directory : str or path-like
        Created if missing.
    scene : Scene
        Gives the wall ids (scene wall order) and the default wall meshes.
    file_format : {"vtp", "vtk"}
        XML PolyData with ``.pvd`` collections (default) or legacy VTK with ``.vtk.series``
        collections; see the module docstring.
    plane_size_m : float, m
        Side of the square drawn for an infinite plane wall when the meshes are taken from
        the scene (default: the largest extent of the scene's domain box).

    Examples
    --------
    >>> w = VtkSeriesWriter("out/vtk", scene)                          # doctest: +SKIP
    >>> w.write(0, 0.0, centres, radii, sphere_body, body_velocities)  # doctest: +SKIP
    >>> w.close()                                                      # doctest: +SKIP
    """

    def __init__(self, directory, scene: Scene, file_format: Literal["vtp", "vtk"] = "vtp",
                 plane_size_m: float | None = None):
        if file_format not in ("vtp", "vtk"):
            raise SceneError(f"The 'file_format' parameter of VtkSeriesWriter must be 'vtp' or 'vtk'. "
                             f"Got {file_format!r} instead.")
        self.directory = Path(directory)
        self.directory.mkdir(parents=True, exist_ok=True)
        self.scene = scene
        self.file_format = file_format
        if plane_size_m is None:
            plane_size_m = float(np.max(np.subtract(scene.domain_hi_m, scene.domain_lo_m)))
        self.plane_size_m = float(plane_size_m)
        self._wall_ids = {w.name: k for k, w in enumerate(scene.walls)}
        self._frames: list[tuple[float, str, str]] = []
        self._closed = False
        self._write_legend()

    # -- public ------------------------------------------------------------------------
    def write(self, frame_index: int, time_s: float, sphere_centres, sphere_radii, sphere_body,
              body_velocities, wall_meshes: Sequence[tuple[str, np.ndarray, np.ndarray]] | None = None) -> None:
        """Write the files of one frame.

        Parameters
        ----------
        frame_index : int
            Number in the file names (``particles_%05d``).
        time_s : float, s
            Run time of the frame (written to the collections).
        sphere_centres : array (S, 3), m
        sphere_radii : array (S,), m
        sphere_body : int array (S,)
            Index of the body owning each sphere.
        body_velocities : array (N, 3), m/s
            Velocity of each body's centre of mass.
        wall_meshes : list of (name, vertices (V, 3) m, triangles (T, 3) int), optional
            Current wall geometry (items may also be wall objects, meshed with
            :func:`backends.geometry.wall_to_mesh`).  Default: the scene's walls where they
            stand initially, so a backend with moving walls passes their current meshes.
        """
        if self._closed:
            raise SceneError("VtkSeriesWriter.write: the writer is closed.")
        if isinstance(frame_index, bool) or not isinstance(frame_index, (int, np.integer)) or frame_index < 0:
            raise SceneError(f"The 'frame_index' parameter of VtkSeriesWriter.write must be an int >= 0. "
                             f"Got {frame_index!r} instead.")
        c = np.asarray(sphere_centres, float).reshape(-1, 3)
        r = np.asarray(sphere_radii, float).reshape(-1)
        b = np.asarray(sphere_body).reshape(-1).astype(np.int64)
        v = np.asarray(body_velocities, float).reshape(-1, 3)
        if not (len(c) == len(r) == len(b)):
            raise SceneError(f"VtkSeriesWriter.write: sphere_centres, sphere_radii and sphere_body must have "
                             f"the same length. Got {len(c)}, {len(r)} and {len(b)}.")
        if len(b) and (b.min() < 0 or b.max() >= len(v)):
            raise SceneError(f"VtkSeriesWriter.write: sphere_body refers to bodies {b.min()}..{b.max()} but "
                             f"body_velocities has {len(v)} rows.")
        if wall_meshes is None:
            wall_meshes = self._scene_meshes()
        vel = v[b] if len(b) else np.zeros((0, 3))
        ext = self.file_format
        pname = f"particles_{int(frame_index):05d}.{ext}"
        wname = f"walls_{int(frame_index):05d}.{ext}"
        wv, wt, wid = self._collect_walls(wall_meshes)
        if ext == "vtp":
            _write_vtp_points(self.directory / pname, c, {"radius": r, "diameter": 2 * r, "body_id": b},
                              {"velocity": vel})
            _write_vtp_polys(self.directory / wname, wv, wt, {"wall_id": wid})
        else:
            title = f"doe-straw particles t={float(time_s):.9g} s"
            _write_legacy_points(self.directory / pname, title, c, {"radius": r, "diameter": 2 * r, "body_id": b},
                                 {"velocity": vel})
            _write_legacy_polys(self.directory / wname, f"doe-straw walls t={float(time_s):.9g} s", wv, wt,
                                {"wall_id": wid})
        self._frames.append((float(time_s), pname, wname))
        self._write_collections()

    def close(self) -> None:
        """Write the final collections (``particles.pvd``/``walls.pvd`` or ``*.vtk.series``)."""
        self._write_collections()
        self._closed = True

    def __enter__(self) -> "VtkSeriesWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    @property
    def collection_paths(self) -> tuple[Path, Path]:
        """Paths of the particles and walls collections."""
        if self.file_format == "vtp":
            return self.directory / "particles.pvd", self.directory / "walls.pvd"
        return self.directory / "particles.vtk.series", self.directory / "walls.vtk.series"

    # -- internals ---------------------------------------------------------------------
    def _scene_meshes(self):
        from .geometry import wall_to_mesh

        out = []
        for w in self.scene.walls:
            m = wall_to_mesh(w, size_m=self.plane_size_m)
            out.append((w.name, m.vertices_m, m.triangles))
        return out

    def _wall_id(self, name: str) -> int:
        if name not in self._wall_ids:
            self._wall_ids[name] = len(self._wall_ids)
            self._write_legend()
        return self._wall_ids[name]

    def _write_legend(self) -> None:
        lines = ["wall_id,name"] + [f"{k},{n}" for n, k in sorted(self._wall_ids.items(), key=lambda kv: kv[1])]
        (self.directory / "wall_ids.csv").write_text("\n".join(lines) + "\n", encoding="utf-8")

    def _collect_walls(self, wall_meshes):
        from .geometry import wall_to_mesh
        from .scene import CylinderWall, MeshWall, PlaneWall, RectangleWall

        verts, tris, ids, offset = [], [], [], 0
        for item in wall_meshes:
            if isinstance(item, (PlaneWall, RectangleWall, CylinderWall, MeshWall)):
                m = wall_to_mesh(item, size_m=self.plane_size_m)
                item = (m.name, m.vertices_m, m.triangles)
            try:
                name, vv, tt = item
            except (TypeError, ValueError):
                raise SceneError("VtkSeriesWriter.write: each item of 'wall_meshes' must be "
                                 f"(name, vertices (V, 3), triangles (T, 3)). Got {item!r} instead.") from None
            vv = np.asarray(vv, float).reshape(-1, 3)
            tt = np.asarray(tt, np.int64).reshape(-1, 3)
            if len(tt) and (tt.min() < 0 or tt.max() >= len(vv)):
                raise SceneError(f"VtkSeriesWriter.write: wall {name!r} has triangle indices out of range of "
                                 f"its {len(vv)} vertices.")
            verts.append(vv)
            tris.append(tt + offset)
            ids.append(np.full(len(tt), self._wall_id(str(name)), np.int64))
            offset += len(vv)
        if not verts:
            return np.zeros((0, 3)), np.zeros((0, 3), np.int64), np.zeros(0, np.int64)
        return np.vstack(verts), np.vstack(tris), np.concatenate(ids)

    def _write_collections(self) -> None:
        ppath, wpath = self.collection_paths
        for path, col in ((ppath, 1), (wpath, 2)):
            if self.file_format == "vtp":
                rows = "\n".join(f'    <DataSet timestep="{t:.12g}" group="" part="0" file="{f[col - 1]}"/>'
                                 for t, *f in self._frames)
                text = ('<?xml version="1.0"?>\n'
                        '<VTKFile type="Collection" version="0.1" byte_order="LittleEndian">\n'
                        "  <Collection>\n" + (rows + "\n" if rows else "") + "  </Collection>\n</VTKFile>\n")
            else:
                text = json.dumps({"file-series-version": "1.0",
                                   "files": [{"name": f[col - 1], "time": t} for t, *f in self._frames]}, indent=1)
            tmp = path.with_name(path.name + ".tmp")
            tmp.write_text(text, encoding="utf-8")
            os.replace(tmp, path)


# --------------------------------------------------------------------------------------
# XML PolyData
# --------------------------------------------------------------------------------------


def _xml_array(name: str | None, a: np.ndarray, ncomp: int = 1, indent: str = "        ") -> str:
    a = np.asarray(a)
    vtype = "Int64" if np.issubdtype(a.dtype, np.integer) else "Float64"
    nm = f' Name="{name}"' if name else ""
    nc = f' NumberOfComponents="{ncomp}"' if ncomp != 1 else ""
    return (f'{indent}<DataArray type="{vtype}"{nm}{nc} format="ascii">\n'
            f"{_fmt(a, 3 * ncomp if ncomp > 1 else 9)}\n{indent}</DataArray>\n")


def _write_vtp_points(path: Path, points: np.ndarray, scalars: dict, vectors: dict) -> None:
    n = len(points)
    parts = ['<?xml version="1.0"?>\n<VTKFile type="PolyData" version="0.1" byte_order="LittleEndian">\n'
             "  <PolyData>\n",
             f'    <Piece NumberOfPoints="{n}" NumberOfVerts="{n}" NumberOfLines="0" NumberOfStrips="0" '
             'NumberOfPolys="0">\n',
             f'      <PointData Scalars="{next(iter(scalars))}" Vectors="{next(iter(vectors))}">\n']
    parts += [_xml_array(k, v) for k, v in scalars.items()]
    parts += [_xml_array(k, v, 3) for k, v in vectors.items()]
    parts.append("      </PointData>\n      <Points>\n")
    parts.append(_xml_array("Points", points, 3))
    parts.append("      </Points>\n      <Verts>\n")
    parts.append(_xml_array("connectivity", np.arange(n, dtype=np.int64)))
    parts.append(_xml_array("offsets", np.arange(1, n + 1, dtype=np.int64)))
    parts.append("      </Verts>\n    </Piece>\n  </PolyData>\n</VTKFile>\n")
    path.write_text("".join(parts), encoding="ascii")


def _write_vtp_polys(path: Path, verts: np.ndarray, tris: np.ndarray, cell_scalars: dict) -> None:
    nv, nt = len(verts), len(tris)
    parts = ['<?xml version="1.0"?>\n<VTKFile type="PolyData" version="0.1" byte_order="LittleEndian">\n'
             "  <PolyData>\n",
             f'    <Piece NumberOfPoints="{nv}" NumberOfVerts="0" NumberOfLines="0" NumberOfStrips="0" '
             f'NumberOfPolys="{nt}">\n',
             f'      <CellData Scalars="{next(iter(cell_scalars))}">\n']
    parts += [_xml_array(k, v) for k, v in cell_scalars.items()]
    parts.append("      </CellData>\n      <Points>\n")
    parts.append(_xml_array("Points", verts, 3))
    parts.append("      </Points>\n      <Polys>\n")
    parts.append(_xml_array("connectivity", tris.reshape(-1)))
    parts.append(_xml_array("offsets", 3 * np.arange(1, nt + 1, dtype=np.int64)))
    parts.append("      </Polys>\n    </Piece>\n  </PolyData>\n</VTKFile>\n")
    path.write_text("".join(parts), encoding="ascii")


# --------------------------------------------------------------------------------------
# legacy VTK
# --------------------------------------------------------------------------------------


def _legacy_type(a: np.ndarray) -> str:
    return "int" if np.issubdtype(np.asarray(a).dtype, np.integer) else "double"


def _legacy_header(title: str, n_points: int, points: np.ndarray) -> list[str]:
    return ["# vtk DataFile Version 3.0\n", title[:255].replace("\n", " ") + "\n", "ASCII\n",
            "DATASET POLYDATA\n", f"POINTS {n_points} double\n", _fmt(points, 3) + ("\n" if n_points else "")]


def _write_legacy_points(path: Path, title: str, points: np.ndarray, scalars: dict, vectors: dict) -> None:
    n = len(points)
    parts = _legacy_header(title, n, points)
    if n:
        cells = np.column_stack([np.ones(n, np.int64), np.arange(n, dtype=np.int64)])
        parts += [f"VERTICES {n} {2 * n}\n", _fmt(cells, 2) + "\n"]
        parts.append(f"POINT_DATA {n}\n")
        for k, v in scalars.items():
            parts += [f"SCALARS {k} {_legacy_type(v)} 1\nLOOKUP_TABLE default\n", _fmt(v, 9) + "\n"]
        for k, v in vectors.items():
            parts += [f"VECTORS {k} double\n", _fmt(v, 3) + "\n"]
    path.write_text("".join(parts), encoding="ascii")


def _write_legacy_polys(path: Path, title: str, verts: np.ndarray, tris: np.ndarray, cell_scalars: dict) -> None:
    nv, nt = len(verts), len(tris)
    parts = _legacy_header(title, nv, verts)
    if nt:
        cells = np.column_stack([np.full(nt, 3, np.int64), tris])
        parts += [f"POLYGONS {nt} {4 * nt}\n", _fmt(cells, 4) + "\n", f"CELL_DATA {nt}\n"]
        for k, v in cell_scalars.items():
            parts += [f"SCALARS {k} {_legacy_type(v)} 1\nLOOKUP_TABLE default\n", _fmt(v, 9) + "\n"]
    path.write_text("".join(parts), encoding="ascii")


# --------------------------------------------------------------------------------------
# reading back (tests, quick checks)
# --------------------------------------------------------------------------------------


def read_vtk_polydata(path) -> dict:
    """Read a file written by :class:`VtkSeriesWriter` (either format) back.

    Returns
    -------
    dict
        ``points`` (n, 3); ``cells`` list of int arrays (vertex or polygon connectivity);
        ``point_data`` and ``cell_data`` dicts name -> array; ``title`` (legacy only).
        A small reader for these files, not a general VTK parser.
    """
    path = Path(path)
    text = path.read_text(encoding="ascii")
    if path.suffix == ".vtp":
        return _read_vtp(text)
    return _read_legacy(text)


def _read_vtp(text: str) -> dict:
    import xml.etree.ElementTree as ET

    root = ET.fromstring(text)
    piece = root.find("PolyData/Piece")

    def arr(el):
        dtype = np.int64 if el.get("type", "").startswith("Int") else float
        vals = np.array((el.text or "").split(), dtype=dtype)
        nc = int(el.get("NumberOfComponents", "1"))
        return vals.reshape(-1, nc) if nc > 1 else vals

    out = {"points": arr(piece.find("Points/DataArray")).reshape(-1, 3), "point_data": {}, "cell_data": {},
           "cells": []}
    for sect, key in (("PointData", "point_data"), ("CellData", "cell_data")):
        el = piece.find(sect)
        if el is not None:
            for da in el.findall("DataArray"):
                out[key][da.get("Name")] = arr(da)
    for kind in ("Verts", "Polys"):
        el = piece.find(kind)
        if el is not None:
            conn = {da.get("Name"): arr(da) for da in el.findall("DataArray")}
            starts = np.concatenate([[0], conn["offsets"][:-1]]) if len(conn["offsets"]) else []
            out["cells"] += [conn["connectivity"][s:e] for s, e in zip(starts, conn["offsets"])]
    out["n_points"] = int(piece.get("NumberOfPoints"))
    return out


def _read_legacy(text: str) -> dict:
    lines = text.splitlines()
    if not lines or not lines[0].startswith("# vtk DataFile"):
        raise SceneError("read_vtk_polydata: not a legacy VTK file (first line must start with '# vtk DataFile').")
    out = {"title": lines[1], "point_data": {}, "cell_data": {}, "cells": []}
    tokens = " ".join(lines[2:]).split()
    k = 0
    section = None
    while k < len(tokens):
        tok = tokens[k]
        if tok == "POINTS":
            n = int(tokens[k + 1])
            out["n_points"] = n
            out["points"] = np.array(tokens[k + 3:k + 3 + 3 * n], float).reshape(n, 3)
            k += 3 + 3 * n
        elif tok in ("VERTICES", "POLYGONS"):
            n, size = int(tokens[k + 1]), int(tokens[k + 2])
            vals = np.array(tokens[k + 3:k + 3 + size], np.int64)
            j = 0
            for _ in range(n):
                out["cells"].append(vals[j + 1:j + 1 + vals[j]])
                j += 1 + vals[j]
            k += 3 + size
        elif tok in ("POINT_DATA", "CELL_DATA"):
            section = "point_data" if tok == "POINT_DATA" else "cell_data"
            count = int(tokens[k + 1])
            k += 2
        elif tok == "SCALARS":
            name, typ = tokens[k + 1], tokens[k + 2]
            k += 4  # SCALARS name type ncomp
            if tokens[k] == "LOOKUP_TABLE":
                k += 2
            vals = np.array(tokens[k:k + count], np.int64 if typ == "int" else float)
            out[section][name] = vals
            k += count
        elif tok == "VECTORS":
            name = tokens[k + 1]
            k += 3
            out[section][name] = np.array(tokens[k:k + 3 * count], float).reshape(count, 3)
            k += 3 * count
        else:
            k += 1
    out.setdefault("points", np.zeros((0, 3)))
    out.setdefault("n_points", 0)
    return out
