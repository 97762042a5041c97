"""Reading what a LIGGGHTS run wrote: dump files, thermo lines, markers, errors; rigid-body
reconstruction of multi-sphere bodies from their spheres.

Frame conventions follow :class:`backends.result.RunResult`.  Body data of multi-sphere
runs come from ``compute rigid`` (centre of mass ``xcm``, quaternion, ``vcm``, ``omega`` as
LIGGGHTS integrates them); the spheres dumped at the start and the end are fitted as a rigid
body against the template (:func:`rigid_fit`, :func:`reconstruct_body`) to check the
insertion poses and the body order.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from straw_errors import BackendError

from ..result import quaternion_to_matrix

__all__ = [
    "DumpFrame",
    "ThermoTable",
    "read_dump",
    "read_text",
    "parse_thermo",
    "parse_markers",
    "find_error_line",
    "quat_multiply",
    "quat_conjugate",
    "matrix_to_quaternion",
    "rigid_fit",
    "reconstruct_body",
    "pose_check",
]


# --------------------------------------------------------------------------------------
# files
# --------------------------------------------------------------------------------------


@dataclass
class DumpFrame:
    """One frame of a LIGGGHTS ``dump custom`` or ``dump local`` file."""

    step: int
    columns: list
    data: np.ndarray  # (n_rows, n_columns)

    def col(self, name: str) -> np.ndarray:
        return self.data[:, self.columns.index(name)]


def read_text(path) -> str:
    """A LIGGGHTS output file as text (it writes a few NUL and non-UTF-8 bytes)."""
    return Path(path).read_bytes().replace(b"\0", b"").decode("utf-8", errors="replace")


def read_dump(path) -> list[DumpFrame]:
    """All frames of a dump file (``ITEM: ATOMS`` or ``ITEM: ENTRIES`` sections)."""
    lines = read_text(path).split("\n")
    frames: list[DumpFrame] = []
    i, n_lines = 0, len(lines)
    step, count = None, 0
    while i < n_lines:
        line = lines[i]
        if line.startswith("ITEM: TIMESTEP"):
            step = int(lines[i + 1].split()[0])
            i += 2
            continue
        if line.startswith("ITEM: NUMBER OF"):
            count = int(lines[i + 1].split()[0])
            i += 2
            continue
        if line.startswith("ITEM: ATOMS") or line.startswith("ITEM: ENTRIES"):
            cols = line.split()[2:]
            rows = lines[i + 1:i + 1 + count]
            if count:
                data = np.array([[float(v) for v in r.split()] for r in rows], float).reshape(count, -1)
            else:
                data = np.zeros((0, len(cols)))
            if data.shape[1] != len(cols):
                raise BackendError(f"LIGGGHTS dump {path}: frame at step {step} has {data.shape[1]} columns, "
                                   f"expected {len(cols)} ({' '.join(cols)}).")
            frames.append(DumpFrame(int(step), cols, data))
            i += 1 + count
            continue
        i += 1
    return frames


@dataclass
class ThermoTable:
    """Thermo lines of a log, one row per time step (the first line printed for a step wins:
    LIGGGHTS prints a step twice at a run boundary, and the second, printed in the setup of
    the next run, counts the mesh forces twice)."""

    columns: list
    steps: np.ndarray
    values: np.ndarray  # (n_rows, n_columns), columns as in ``columns`` (step included)

    def column(self, name: str) -> np.ndarray:
        return self.values[:, self.columns.index(name)]

    def at_steps(self, steps) -> np.ndarray:
        """Rows at the given steps; a step without a line takes the last line before it."""
        idx = np.searchsorted(self.steps, np.asarray(steps), side="right") - 1
        return self.values[np.clip(idx, 0, len(self.steps) - 1)]


def parse_thermo(text: str, n_columns: int) -> ThermoTable:
    """Thermo lines of a log: rows of ``n_columns`` numbers after a ``Step ...`` header."""
    rows: dict[int, list[float]] = {}
    header: list[str] | None = None
    active = False
    for line in text.split("\n"):
        s = line.strip()
        if s.startswith("Step ") or s == "Step":
            header = s.split()
            active = True
            continue
        if not active:
            continue
        if s.startswith("Loop time") or s.startswith("ERROR") or not s:
            active = False
            continue
        parts = s.split()
        if len(parts) != n_columns:
            continue
        try:
            vals = [float(v) for v in parts]
        except ValueError:
            continue
        st = int(vals[0])
        if st not in rows:
            rows[st] = vals
    steps = np.array(sorted(rows), dtype=np.int64)
    values = np.array([rows[s] for s in steps], float).reshape(len(steps), n_columns)
    return ThermoTable(header or [], steps, values)


_MARK = re.compile(r"^DOE_STRAW (.*)$")


def parse_markers(text: str) -> list[str]:
    """The ``DOE_STRAW ...`` lines printed by the script (stage starts and ends, at rest)."""
    out = []
    for line in text.split("\n"):
        m = _MARK.match(line.strip())
        if m:
            out.append(m.group(1).strip())
    return out


def find_error_line(text: str) -> str | None:
    """The first LIGGGHTS ``ERROR`` line (``ERROR: ...`` or ``ERROR on proc N: ...``)."""
    for line in text.split("\n"):
        s = line.strip()
        if s.startswith("ERROR"):
            # the binary prints some garbage bytes after the source location
            m = re.match(r"^(ERROR.*?\(\S+:\d+\))", s)
            return m.group(1) if m else s
    return None


# --------------------------------------------------------------------------------------
# rotations and rigid fits
# --------------------------------------------------------------------------------------


def quat_multiply(a, b) -> np.ndarray:
    """Hamilton product of quaternions (w, x, y, z); broadcasts over leading axes."""
    a = np.asarray(a, float)
    b = np.asarray(b, float)
    w1, x1, y1, z1 = np.moveaxis(a, -1, 0)
    w2, x2, y2, z2 = np.moveaxis(b, -1, 0)
    return np.stack([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
                     w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                     w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
                     w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2], axis=-1)


def quat_conjugate(q) -> np.ndarray:
    q = np.array(q, float)
    q[..., 1:] *= -1
    return q


def matrix_to_quaternion(R) -> np.ndarray:
    """Unit quaternion (w, x, y, z) with ``w >= 0`` of a rotation matrix (Shepperd's method)."""
    R = np.asarray(R, float)
    tr = np.trace(R)
    if tr > 0:
        s = 2.0 * math.sqrt(tr + 1.0)
        q = [0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s]
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = 2.0 * math.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2])
        q = [(R[2, 1] - R[1, 2]) / s, 0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s]
    elif R[1, 1] > R[2, 2]:
        s = 2.0 * math.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2])
        q = [(R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s]
    else:
        s = 2.0 * math.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1])
        q = [(R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s]
    q = np.array(q)
    q /= np.linalg.norm(q)
    return q if q[0] >= 0 else -q


def rigid_fit(body_points, world_points, reference_rotation=None) -> tuple[np.ndarray, np.ndarray, float]:
    """Least-squares rigid motion ``world ~= R @ body + t`` (Kabsch).

    Parameters
    ----------
    body_points : array (n, 3)
        Sphere centres in the body frame (relative to the centre of mass).
    world_points : array (n, 3)
    reference_rotation : array (3, 3), optional
        Used where the fit does not determine the rotation: with one sphere (the rotation is
        returned as it is) or with collinear spheres (the spin about their line is taken
        from it).

    Returns
    -------
    R : array (3, 3)
    t : array (3,)
        World position of the body-frame origin (the centre of mass).
    rms : float
        Root-mean-square residual, m.
    """
    P = np.asarray(body_points, float).reshape(-1, 3)
    X = np.asarray(world_points, float).reshape(-1, 3)
    ref = np.eye(3) if reference_rotation is None else np.asarray(reference_rotation, float)
    pc, xc = P.mean(0), X.mean(0)
    A, B = P - pc, X - xc
    scale = max(float(np.abs(A).max()) if len(A) else 0.0, 1e-300)
    sv = np.linalg.svd(A, compute_uv=False) if len(A) > 1 else np.zeros(3)
    rank = int(np.sum(sv > 1e-9 * scale * math.sqrt(len(A)))) if len(A) > 1 else 0
    if rank == 0:
        R = ref
    elif rank == 1:
        # collinear: rotate the reference so that its image of the line matches, keep its spin
        u = A[np.argmax(np.linalg.norm(A, axis=1))]
        u = u / np.linalg.norm(u)
        sgn = np.sign(A @ u)
        w = (sgn[:, None] * B).sum(0)
        w = w / np.linalg.norm(w)
        a = ref @ u
        R = _rotation_between(a, w) @ ref
    else:
        H = A.T @ B
        U, _, Vt = np.linalg.svd(H)
        d = np.sign(np.linalg.det(Vt.T @ U.T))
        R = Vt.T @ np.diag([1.0, 1.0, d]) @ U.T
    t = xc - R @ pc
    res = X - (P @ R.T + t)
    return R, t, float(np.sqrt(np.mean(np.sum(res * res, axis=1)))) if len(res) else 0.0


def _rotation_between(a, b) -> np.ndarray:
    """Smallest rotation taking unit vector ``a`` to unit vector ``b``."""
    v = np.cross(a, b)
    c = float(np.dot(a, b))
    s = float(np.linalg.norm(v))
    if s < 1e-15:
        if c > 0:
            return np.eye(3)
        helper = np.zeros(3)
        helper[int(np.argmin(np.abs(a)))] = 1.0
        k = np.cross(a, helper)
        k /= np.linalg.norm(k)
        return 2 * np.outer(k, k) - np.eye(3)
    k = v / s
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    ang = math.atan2(s, c)
    return np.eye(3) + math.sin(ang) * K + (1 - math.cos(ang)) * (K @ K)


def reconstruct_body(body_points, x, v, omega_atoms=None, reference_rotation=None) -> dict:
    """Centre of mass, quaternion, velocity and angular velocity of a rigid body from its spheres.

    Parameters
    ----------
    body_points : array (n, 3)
        Template sphere centres (principal frame, relative to the centre of mass).
    x, v : arrays (n, 3)
        World positions and velocities of the spheres.
    omega_atoms : array (n, 3), optional
        Angular velocities LIGGGHTS stores on the spheres of a multi-sphere body (all equal
        to the body's); used for the spin about the line of collinear spheres, which the
        velocities cannot give.
    reference_rotation : array (3, 3), optional
        See :func:`rigid_fit`.

    Returns
    -------
    dict with ``position_m`` (3,), ``quaternion`` (4,), ``velocity_m_s`` (3,),
    ``angular_velocity_rad_s`` (3,), ``fit_rms_m`` (float).
        The angular velocity is the least-squares solution of ``v_i = v + omega x r_i``
        (``r_i`` the sphere offsets from the centre of mass), with the component the
        spheres do not determine taken from ``omega_atoms``.
    """
    P = np.asarray(body_points, float).reshape(-1, 3)
    X = np.asarray(x, float).reshape(-1, 3)
    V = np.asarray(v, float).reshape(-1, 3)
    R, t, rms = rigid_fit(P, X, reference_rotation)
    r = X - t
    prior = np.zeros(3) if omega_atoms is None else np.asarray(omega_atoms, float).reshape(-1, 3).mean(0)
    n = len(P)
    # unknowns (v_com, omega): v_i = v_com - [r_i]x omega, solved for the deviation from the prior
    A = np.zeros((3 * n, 6))
    rhs = (V - np.cross(prior, r)).reshape(-1)
    for i in range(n):
        rx = np.array([[0, -r[i, 2], r[i, 1]], [r[i, 2], 0, -r[i, 0]], [-r[i, 1], r[i, 0], 0]])
        A[3 * i:3 * i + 3, :3] = np.eye(3)
        A[3 * i:3 * i + 3, 3:] = -rx
    sol, *_ = np.linalg.lstsq(A, rhs, rcond=1e-10)   # minimum-norm: unobservable spin keeps the prior
    return {"position_m": t, "quaternion": matrix_to_quaternion(R), "velocity_m_s": sol[:3],
            "angular_velocity_rad_s": prior + sol[3:], "fit_rms_m": rms}


def pose_check(templates: dict, bodies: list, atoms: DumpFrame, body_frame: DumpFrame | None) -> dict:
    """Compare the realised initial poses with the requested ones.

    Parameters
    ----------
    templates : dict of name -> ParticleTemplate
    bodies : list of Body
        Requested poses, in result order.
    atoms : DumpFrame
        Initial sphere dump (columns id, type, [id_multisphere], x, y, z, ...).
    body_frame : DumpFrame, optional
        Initial ``compute rigid`` rows (xcm, quat, ...), multi-sphere runs.

    Returns
    -------
    dict
        ``max_sphere_error_m``: largest distance between a realised sphere centre and where
        the requested pose puts it; ``max_com_error_m``: largest distance between LIGGGHTS'
        centre of mass and the requested one; ``max_orientation_error_rad``: largest angle
        between LIGGGHTS' body orientation and the requested one; ``max_fit_com_offset_m``:
        largest distance between LIGGGHTS' centre of mass and the centre of mass of the
        template fitted to the spheres (zero when the spheres sit on the template; with
        ``use_volume`` LIGGGHTS would re-centre them on a Monte-Carlo estimate).
    """
    x = np.column_stack([atoms.col("x"), atoms.col("y"), atoms.col("z")])
    has_body = "id_multisphere" in atoms.columns
    owner = (atoms.col("id_multisphere").astype(int) - 1) if has_body else np.arange(len(x))
    sph_err, com_err, ang_err, fit_off = 0.0, 0.0, 0.0, 0.0
    for i, b in enumerate(bodies):
        t = templates[b.template]
        rot = quaternion_to_matrix(b.quaternion)
        want = np.asarray(b.position_m, float) + t.centres_m @ rot.T
        got = x[owner == i]
        if len(got) != t.n_spheres:
            raise BackendError(f"LIGGGHTS placed {len(got)} spheres for body {i} (template {b.template!r}, "
                               f"{t.n_spheres} spheres).")
        # the spheres of one body come in template order (atom ids are consecutive)
        sph_err = max(sph_err, float(np.linalg.norm(got - want, axis=1).max()))
        if body_frame is not None:
            row = body_frame.data[i]
            com_err = max(com_err, float(np.linalg.norm(row[:3] - np.asarray(b.position_m, float))))
            q = row[3:7] / np.linalg.norm(row[3:7])
            d = abs(float(np.dot(q, np.asarray(b.quaternion, float) / np.linalg.norm(b.quaternion))))
            ang_err = max(ang_err, 2.0 * math.acos(min(1.0, d)))
            _, tfit, _ = rigid_fit(t.centres_m, got, rot)
            fit_off = max(fit_off, float(np.linalg.norm(tfit - row[:3])))
        else:
            com_err = max(com_err, float(np.linalg.norm(got.mean(0) - want.mean(0))))
    return {"max_sphere_error_m": sph_err, "max_com_error_m": com_err, "max_orientation_error_rad": ang_err,
            "max_fit_com_offset_m": fit_off, "n_bodies": len(bodies)}
