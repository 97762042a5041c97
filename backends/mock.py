"""A fast backend that answers scenes from closed-form physics instead of DEM.

It exists to test what is built on top of backends (designs, campaigns, reports) in
milliseconds.  It recognises the scene by ``scene.meta["test"]`` and synthesises the
recorded trajectories that an ideal experiment would produce:

* ``drop``: ballistic fall and rebounds with ``v_out = e v_in`` (so ``h = e^2 H``);
* ``pipe-collision``: a frictionless bead on the circular pipe, impact with ``e``;
* ``pair-collision``: two equal beads, the two-body restitution relations;
* ``inclined-plate``: the body rides on the plate until ``tan(alpha) = mu_s``, then slides
  with ``a = g (sin alpha - mu_s cos alpha)``;
* ``slope``: the body stops at the energy-balance distance ``s0 (sin b - mu_r cos b) / mu_r``;
* ``lifting-cylinder`` and ``side-plate``: bodies heaped into a cone (or a slope) whose angle
  is a smooth made-up function ``atan(0.25 + 0.5 mu_s + 3 mu_r + k (L - 10 mm))`` of the
  particle-particle friction coefficients, ``k = 0.004 / mm`` in the side-plate test only.

Scene meta keys read (written by the virtual tests): ``test``, ``parameters`` (the
``<pair>.<name>`` table), ``wall_pair``, ``particle_pair`` and the test-specific keys named
in each responder.  A scene it does not recognise raises :class:`BackendError`.
"""

from __future__ import annotations

import math
import time

import numpy as np

from straw_errors import BackendError
from .result import RunDiagnostics, RunResult

G = 9.81
MOCK_VERSION = "mock-2"


def mock_angle_of_repose_deg(mu_s: float, mu_r: float, length_mm: float = 10.0, length_effect: bool = False) -> float:
    """The made-up angle of repose of the mock backend, deg."""
    k = 0.004 * (length_mm - 10.0) if length_effect else 0.0
    return math.degrees(math.atan(0.25 + 0.5 * mu_s + 3.0 * mu_r + k))


class MockBackend:
    """Closed-form stand-in for a DEM engine (see module docstring)."""

    name = "mock"

    def version(self) -> str:
        return MOCK_VERSION

    def available(self) -> bool:
        return True

    def run(self, scene, *, progress: bool | None = None) -> RunResult:
        test = scene.meta.get("test")
        fn = getattr(self, "_" + str(test).replace("-", "_"), None)
        if fn is None:
            raise BackendError(f"the mock backend cannot answer scenes of test {test!r}; it knows drop, "
                               "pipe-collision, pair-collision, inclined-plate, slope, lifting-cylinder, side-plate.")
        t0 = time.perf_counter()
        frames = fn(scene)
        return self._result(scene, frames, time.perf_counter() - t0)

    # -- helpers ------------------------------------------------------------------------------
    @staticmethod
    def _param(scene, pair_key: str, name: str) -> float:
        return float(scene.meta["parameters"][f"{scene.meta[pair_key]}.{name}"])

    @staticmethod
    def _times(scene) -> np.ndarray:
        dt = scene.record.interval_s or scene.duration_s / 200.0
        n = int(math.floor(scene.duration_s / dt + 1e-9))
        t = np.arange(n + 1) * dt
        if t[-1] < scene.duration_s - 1e-12:
            t = np.append(t, scene.duration_s)
        return t

    def _result(self, scene, frames, wall_s) -> RunResult:
        t, pos, vel = frames["t"], frames["pos"], frames["vel"]
        nf, nb = pos.shape[:2]
        quat = frames.get("quat")
        if quat is None:
            quat = np.zeros((nf, nb, 4))
            for i, name in enumerate(frames["templates"]):
                quat[:, i] = frames.get("q0", [None] * nb)[i] or (1.0, 0.0, 0.0, 0.0)
        templates = frames["templates"]
        mass = np.array([scene.templates[n].mass_kg for n in templates])
        ke = 0.5 * np.sum(mass[None, :] * np.sum(vel**2, axis=2), axis=1)
        diag = RunDiagnostics(
            backend=self.name, backend_version=self.version(), steps=len(t) - 1,
            simulated_time_s=float(t[-1]), wall_time_s=wall_s, timestep_s=float(t[1] - t[0]) if len(t) > 1 else 0.0,
            at_rest=bool(ke[-1] < 1e-9 * max(nb, 1)), stage_end_s=list(np.cumsum([s.duration_s for s in scene.stages])),
            n_bodies=nb, n_spheres=int(sum(scene.templates[n].n_spheres for n in templates)),
        )
        return RunResult(list(templates), t, pos, quat, vel, np.zeros_like(vel),
                         {w.name: np.zeros((nf, 3)) for w in scene.walls}, t.copy(), ke, diag)

    @staticmethod
    def _explicit(scene):
        return [b.template for b in scene.bodies], [b.quaternion for b in scene.bodies]

    # -- responders -----------------------------------------------------------------------------
    def _drop(self, scene):
        e = self._param(scene, "wall_pair", "restitution")
        r, H = scene.meta["rest_height_m"], scene.meta["release_height_m"]
        t = self._times(scene)
        z = np.empty_like(t)
        vz = np.empty_like(t)
        # piecewise ballistic flights between impacts at z = r
        t_imp = math.sqrt(2 * H / G)
        v_up = e * G * t_imp
        for k, tk in enumerate(t):
            if tk <= t_imp:
                z[k] = r + H - 0.5 * G * tk**2
                vz[k] = -G * tk
            else:
                tau, v = tk - t_imp, v_up
                flight = 2 * v / G
                while flight > 0 and tau > flight:
                    tau -= flight
                    v *= e
                    flight = 2 * v / G
                z[k] = r + v * tau - 0.5 * G * tau**2
                vz[k] = v - G * tau
        pos = np.zeros((len(t), 1, 3))
        vel = np.zeros((len(t), 1, 3))
        pos[:, 0, 2] = z
        vel[:, 0, 2] = vz
        names, q0 = self._explicit(scene)
        return {"t": t, "pos": pos, "vel": vel, "templates": names, "q0": q0}

    def _bead_paths(self, scene, n_bodies: int):
        """Frictionless beads on a circle of radius Rc, impacts at theta = 0 (see pipe tests)."""
        Rc = scene.meta["path_radius_m"]
        t = self._times(scene)
        dt_int = min(1e-4, (t[1] - t[0]) / 4 if len(t) > 1 else 1e-4)
        theta = np.array(scene.meta["start_angles_rad"], float)
        omega = np.zeros(n_bodies)
        out_th = np.zeros((len(t), n_bodies))
        out_om = np.zeros((len(t), n_bodies))
        e_wall = self._param(scene, "wall_pair", "restitution")
        e_pair = self._param(scene, "particle_pair", "restitution")
        th_c = math.acos(max(-1.0, 1.0 - scene.meta.get("impact_height_m", 0.0) / Rc))
        tt, k = 0.0, 0
        while k < len(t):
            while k < len(t) and t[k] <= tt + 1e-12:
                out_th[k], out_om[k] = theta, omega
                k += 1
            # symplectic Euler on theta'' = -(g/Rc) sin(theta)
            omega = omega - dt_int * G / Rc * np.sin(theta)
            new = theta + dt_int * omega
            if n_bodies == 1 and scene.meta.get("end_wall_at_zero", True):
                # the end wall at theta = 0 faces +theta; the bead comes from theta > 0
                if new[0] <= 0.0 and omega[0] < 0:
                    new[0] = abs(new[0])
                    omega[0] = -e_wall * omega[0]
            elif n_bodies == 2:
                # body 0 (striker) comes from theta < 0, body 1 rests at 0; they touch when the
                # striker is at -theta_c (meta "impact_height_m" = Rc (1 - cos theta_c))
                if new[0] >= new[1] - th_c and omega[0] > omega[1]:
                    u0, u1 = omega
                    omega = np.array([0.5 * (u0 + u1) - 0.5 * e_pair * (u0 - u1),
                                      0.5 * (u0 + u1) + 0.5 * e_pair * (u0 - u1)])
                    new = theta + dt_int * omega
            theta = new
            tt += dt_int
        return t, out_th, out_om, Rc

    def _pipe_frames(self, scene, n_bodies):
        t, th, om, Rc = self._bead_paths(scene, n_bodies)
        centre = np.asarray(scene.meta["path_centre_m"], float)
        pos = np.zeros((len(t), n_bodies, 3))
        vel = np.zeros((len(t), n_bodies, 3))
        pos[..., 0] = centre[0] + Rc * np.sin(th)
        pos[..., 1] = np.asarray(scene.meta.get("body_y_m", [0.0] * n_bodies))[None, :]
        pos[..., 2] = centre[2] - Rc * np.cos(th)
        vel[..., 0] = Rc * np.cos(th) * om
        vel[..., 2] = Rc * np.sin(th) * om
        names, q0 = self._explicit(scene)
        return {"t": t, "pos": pos, "vel": vel, "templates": names, "q0": q0}

    def _pipe_collision(self, scene):
        return self._pipe_frames(scene, 1)

    def _pair_collision(self, scene):
        return self._pipe_frames(scene, 2)

    def _inclined_plate(self, scene):
        mu = self._param(scene, "wall_pair", "static_friction")
        t = self._times(scene)
        t0, rate = scene.meta["tilt_start_s"], scene.meta["tilt_rate_rad_s"]
        a_on = math.atan(mu)
        p0 = np.asarray(scene.bodies[0].position_m, float)
        pos = np.zeros((len(t), 1, 3))
        vel = np.zeros((len(t), 1, 3))
        s, v, prev = 0.0, 0.0, 0.0
        for k, tk in enumerate(t):
            a = rate * max(tk - t0, 0.0)
            if a > a_on:
                # integrate along-slope sliding from the onset time in small steps
                t_on = t0 + a_on / rate
                tau = max(prev, t_on)
                while tau < tk:
                    h = min(1e-4, tk - tau)
                    aa = rate * (tau - t0)
                    v += h * G * (math.sin(aa) - mu * math.cos(aa))
                    s += h * v
                    tau += h
                prev = tk
            d = np.array([math.cos(a), 0.0, -math.sin(a)])
            nrm = np.array([math.sin(a), 0.0, math.cos(a)])
            rel = p0[0] + s
            pos[k, 0] = rel * d + p0[2] * nrm
            omega = np.array([0.0, rate if tk >= t0 else 0.0, 0.0])
            vel[k, 0] = np.cross(omega, pos[k, 0]) + v * d
        names, q0 = self._explicit(scene)
        return {"t": t, "pos": pos, "vel": vel, "templates": names, "q0": q0}

    def _slope(self, scene):
        mu_r = self._param(scene, "wall_pair", "rolling_friction")
        s0, beta = scene.meta["start_distance_m"], scene.meta["incline_rad"]
        r = scene.meta["rest_height_m"]
        s = s0 * (math.sin(beta) - mu_r * math.cos(beta)) / mu_r if mu_r > 0 else math.inf
        s = max(s, 0.0) if math.isfinite(s) else scene.meta.get("plate_length_m", 1.0)
        t = np.array([0.0, scene.duration_s])
        pos = np.zeros((2, 1, 3))
        pos[0, 0] = scene.bodies[0].position_m
        pos[1, 0] = (s, 0.0, r)
        names, q0 = self._explicit(scene)
        return {"t": t, "pos": pos, "vel": np.zeros_like(pos), "templates": names, "q0": q0}

    def _heap(self, scene, angle_deg: float, one_sided: bool):
        """Bodies heaped into a cone (or a ramp) of the given angle.

        The surface is tiled by bodies lying on it (rings around the cone axis, or rows
        across the ramp) so that the heap has a clean flank; the other bodies are placed
        below the surface, and what does not fit on the base (or in the box) lies on the
        floor outside.
        """
        names = [b.template for b in scene.bodies]
        for f in scene.fills:
            names += [f.template] * f.count
        n = len(names)
        tpl = scene.templates[names[0]]
        r = float(tpl.radii_m.max())
        length = float(np.ptp(tpl.centres_m[:, 0])) + 2 * r
        tan = math.tan(math.radians(angle_deg))
        rng = np.random.default_rng(scene.fills[0].seed if scene.fills else 0)
        pos, quat = [], []
        if one_sided:
            W, x0, Lb = scene.meta["box_width_m"], scene.meta["box_back_x_m"], scene.meta["box_length_m"]
            per_row = max(1, int(W // length))
            x = x0 + r
            while x < x0 + Lb - r and len(pos) < n:
                for j in range(per_row):
                    y = -W / 2 + (j + 0.5) * W / per_row
                    pos.append((x, y, tan * (x0 + Lb - x) - r))
                    quat.append((math.cos(math.pi / 4), 0.0, 0.0, math.sin(math.pi / 4)))
                x += 2 * r
            m = len(pos)
            xs = x0 + Lb * rng.random(n - m)
            zs = rng.random(n - m) * np.maximum(tan * (x0 + Lb - xs) - 3 * r, 0.0)
            inner = [(x, (rng.random() - 0.5) * W, z) for x, z in zip(xs, zs)]
            floor = (x0 + Lb + 0.05, 0.0, r)
        else:
            R = scene.meta.get("base_radius_m", 0.05)
            cx, cy = scene.meta.get("base_centre_xy_m", (0.0, 0.0))
            # straws lie down the generatrix, their sphere tops on the cone, in rings that
            # continue each other's row of spheres at the straw's own sphere pitch (the straws
            # of neighbouring rings overlap by their end caps, which the mock does not mind),
            # 1.5 straw diameters apart round each ring (farther when the fill has fewer
            # straws than the rings need): every side view and every section
            # through the axis then shows the cone's straight flank.  Lying round the rings
            # (tangentially, the earlier tiling) they made a staircase one straw diameter per
            # step, whose fitted flank read 0.5-0.8 deg low in side views depending on where
            # the fit window cut the steps.
            xs_t = np.sort(tpl.centres_m[:, 0])
            span = float(xs_t[-1] - xs_t[0])               # of the sphere centres along the straw
            pitch = float(np.diff(xs_t).min()) if xs_t.size > 1 else 2 * r
            alpha = math.atan(tan)
            ca, sa = math.cos(alpha), math.sin(alpha)
            rings = []
            rho = R - r * sa - 0.5 * span * ca             # outer ring: its last sphere r sin(alpha) inside the rim
            while rho > 0.5 * span * ca:
                rings.append(rho)
                rho -= (span + pitch) * ca
            gap = 3 * r                                    # wider apart when there are too few straws
            while gap < R and sum(max(1, int(2 * math.pi * q // gap)) for q in rings) > n:
                gap *= 1.1
            for rho in rings:
                k = max(1, int(2 * math.pi * rho // gap))
                if len(pos) + k > n:
                    break
                for j in range(k):
                    ph = 2 * math.pi * (j + 0.5 * (len(pos) % 2)) / k
                    pos.append((cx + rho * math.cos(ph), cy + rho * math.sin(ph), tan * (R - rho) - r))
                    # axis along (cos ph cos alpha, sin ph cos alpha, -sin alpha): turned about y
                    # by alpha, then about z by ph, q = q_z(ph) q_y(alpha)
                    c1, s1 = math.cos(0.5 * ph), math.sin(0.5 * ph)
                    c2, s2 = math.cos(0.5 * alpha), math.sin(0.5 * alpha)
                    quat.append((c1 * c2, -s1 * s2, c1 * s2, s1 * c2))
            m = len(pos)
            rr = R * np.sqrt(rng.random(n - m))
            ph = rng.random(n - m) * 2 * math.pi
            zs = rng.random(n - m) * np.maximum(tan * (R - rr) - 3 * r, 0.0)
            inner = list(zip(cx + rr * np.cos(ph), cy + rr * np.sin(ph), zs))
            floor = (cx + R + 0.05, cy, -0.05 + r)
        # heap volume available below the surface (loose packing) decides how many stay
        base_z = scene.meta.get("base_z_m", 0.0)
        n_keep = int(0.5 * len(inner))
        for i, p in enumerate(inner):
            pos.append((p[0], p[1], p[2] + base_z + r) if i < n_keep else floor)
            quat.append((1.0, 0.0, 0.0, 0.0))
        pos = np.array(pos[:n])[None]
        quat = np.array(quat[:n])[None]
        pos = np.concatenate([pos, pos], axis=0)
        t = np.array([0.0, scene.duration_s])
        return {"t": t, "pos": pos, "vel": np.zeros_like(pos), "quat": np.concatenate([quat, quat], 0),
                "templates": names}

    def _lifting_cylinder(self, scene):
        mu_s = self._param(scene, "particle_pair", "static_friction")
        mu_r = self._param(scene, "particle_pair", "rolling_friction")
        return self._heap(scene, mock_angle_of_repose_deg(mu_s, mu_r), one_sided=False)

    def _side_plate(self, scene):
        mu_s = self._param(scene, "particle_pair", "static_friction")
        mu_r = self._param(scene, "particle_pair", "rolling_friction")
        L = scene.meta.get("straw_length_mm", 10.0)
        return self._heap(scene, mock_angle_of_repose_deg(mu_s, mu_r, L, True), one_sided=True)
