"""What a backend returns for a scene: recorded frames, final state and diagnostics."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from . import detmath


@dataclass
class RunDiagnostics:
    """How the run went.

    Attributes
    ----------
    backend, backend_version : str
    steps : int
        Time steps taken.
    simulated_time_s, wall_time_s, timestep_s : float
    at_rest : bool
        Whether the last stage ended by its at-rest condition (or, with no condition, whether
        the final kinetic energy is below 1e-9 J per body).
    stage_end_s : list of float
        Run time at which each stage ended.
    n_bodies, n_spheres : int
    extra : dict
        Backend-specific information (log path, input files, ...).
    """

    backend: str
    backend_version: str
    steps: int
    simulated_time_s: float
    wall_time_s: float
    timestep_s: float
    at_rest: bool
    stage_end_s: list = field(default_factory=list)
    n_bodies: int = 0
    n_spheres: int = 0
    extra: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        return {
            "backend": self.backend,
            "backend_version": self.backend_version,
            "steps": int(self.steps),
            "simulated_time_s": float(self.simulated_time_s),
            "wall_time_s": float(self.wall_time_s),
            "timestep_s": float(self.timestep_s),
            "at_rest": bool(self.at_rest),
            "stage_end_s": [float(t) for t in self.stage_end_s],
            "n_bodies": int(self.n_bodies),
            "n_spheres": int(self.n_spheres),
        }


@dataclass
class RunResult:
    """Recorded output of one run.

    Frames are taken at t = 0, every ``Record.interval_s`` and at the end of the run (the
    last frame is always the final state).  Body order is: explicit bodies in scene order,
    then each fill's bodies.

    Attributes
    ----------
    body_templates : list of str, length n_bodies
    times_s : array (n_frames,)
    positions_m : array (n_frames, n_bodies, 3)  centre of mass
    quaternions : array (n_frames, n_bodies, 4)  (w, x, y, z), body -> world
    velocities_m_s : array (n_frames, n_bodies, 3)
    angular_velocities_rad_s : array (n_frames, n_bodies, 3)  world frame
    wall_forces_n : dict wall name -> array (n_frames, 3)
        Total force exerted by the particles on the wall at each frame.
    energy_times_s, kinetic_energy_j : arrays (n_energy,)
        Total kinetic energy (translational + rotational).
    diagnostics : RunDiagnostics
    """

    body_templates: list
    times_s: np.ndarray
    positions_m: np.ndarray
    quaternions: np.ndarray
    velocities_m_s: np.ndarray
    angular_velocities_rad_s: np.ndarray
    wall_forces_n: dict
    energy_times_s: np.ndarray
    kinetic_energy_j: np.ndarray
    diagnostics: RunDiagnostics

    @property
    def n_bodies(self) -> int:
        return len(self.body_templates)

    @property
    def final_positions_m(self) -> np.ndarray:
        return self.positions_m[-1]

    @property
    def final_quaternions(self) -> np.ndarray:
        return self.quaternions[-1]

    def sphere_positions_m(self, templates: dict, frame: int = -1) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """World positions of all spheres at one frame.

        Returns
        -------
        centres : array (n_spheres, 3), m
        radii : array (n_spheres,), m
        body : int array (n_spheres,), index of the owning body
        """
        centres, radii, owner = [], [], []
        for i, name in enumerate(self.body_templates):
            t = templates[name]
            rot = quaternion_to_matrix(self.quaternions[frame, i])
            centres.append(self.positions_m[frame, i] + detmath.rotate_rows(t.centres_m, rot))
            radii.append(t.radii_m)
            owner.append(np.full(t.n_spheres, i))
        if not centres:
            return np.zeros((0, 3)), np.zeros(0), np.zeros(0, int)
        return np.vstack(centres), np.concatenate(radii), np.concatenate(owner)


def quaternion_to_matrix(q) -> np.ndarray:
    """Rotation matrix (3, 3) of a unit quaternion (w, x, y, z)."""
    q = np.asarray(q, float)
    w, x, y, z = q / detmath.norm3(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def axis_angle_quaternion(axis, angle_rad: float) -> tuple[float, float, float, float]:
    """Unit quaternion of a rotation by ``angle_rad`` about ``axis``."""
    a = np.asarray(axis, float)
    a = a / detmath.norm3(a)
    s = detmath.sin(0.5 * float(angle_rad))
    return (float(detmath.cos(0.5 * float(angle_rad))), float(a[0] * s), float(a[1] * s), float(a[2] * s))
