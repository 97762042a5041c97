"""The built-in Numba DEM engine: :class:`NumbaBackend`.

A scene is packed once into flat arrays (bodies, spheres, walls, contact parameters), then
the run advances in njit-compiled blocks of many steps between record / check points, so
there is no per-step Python work.  See the sibling modules for the physics:

* :mod:`.kernels` -- Hertz-Mindlin (no slip) contact law, quaternions, closest points;
* :mod:`.forces` -- sphere-sphere and sphere-wall loops, the damping share of a body pair
  (effective mass / number of simultaneous sphere contacts of the two bodies), mesh-contact
  deduplication;
* :mod:`.integrate` -- leapfrog velocity Verlet, the symplectic rigid-body rotation,
  rolling friction with its stop limiter, kinematic walls;
* :mod:`.neighbours` -- cell grid and Verlet lists (rebuilt when a sphere moved more than
  half the skin).

Every kernel exists in a serial and a parallel (``prange`` over chunks) form; one driver
(:func:`advance`) runs either, by the number of chunks: scenes of fewer than
``PARALLEL_MIN_SPHERES`` spheres run the serial ones, larger scenes always run
``PARALLEL_CHUNKS`` chunks on however many threads there are (one thread runs them one after
the other).  Forces of the chunks go to separate buffers that are summed in chunk order, so a
run gives the same bits for any thread count.

Reproducibility across machines
-------------------------------
The loops use only IEEE-exact operations (``+ - * /``, ``sqrt``; Numba fuses no multiply-adds
without ``fastmath``) and :mod:`backends.detmath`'s sine and cosine, and the scene is packed
with :mod:`backends.detmath`'s fixed-order sums instead of BLAS, so a seed gives the same
run on every CPU, BLAS kernel and C library build (tests/test_reproducibility.py).  Contact velocities are predicted at the end of the step
(``v + dt/2 a``), which makes the damping second-order accurate.

Normal force and "no attraction"
--------------------------------
With EDEM's damping, ``gamma_n = -2 sqrt(5/6) beta sqrt(S_n m*)``, the damped Hertz
oscillator rebounds with *exactly* the input restitution at any speed -- but only if the
total normal force may become slightly attractive at the very end of the contact (where the
damping term outweighs the elastic one).  Clamping it at >= 0 raises the rebound (input
e = 0.357 gives 0.439).  The default (``clamp_normal_force=False``) therefore keeps EDEM's
behaviour; the friction cap and the rolling torque always use ``max(F_n, 0)``.

Contact-model presets
---------------------
``NumbaBackend(contact_model=...)`` selects the rolling law and its lever arm, the twist, the
damping of simultaneous contacts, the tangential law and the contact velocities as one set
(:mod:`.presets`).  They are integer codes in ``P[1]`` (``ip``, :mod:`.forces`) and flags in
``fp`` (``FP_PREDICT``, ``FP_COUPLES``), read per block of contacts, per contact or per body,
so every preset runs the same compiled kernels; ``"edem"`` (the default) is the engine's
original behaviour bit for bit.

Time step
---------
At the default 20 % of the Rayleigh time a soft straw contact lasts only ~7 steps and the
rebound of a straw sphere is 4-6 % below the input e; 2-5 % of the Rayleigh time
(``Scene.rayleigh_fraction``) brings it within 0.1-1 %.
"""

from __future__ import annotations

import math
import sys
import time

import numba
import numpy as np
from numba import njit

from straw_errors import SceneError, SimulationDiverged

from .. import detmath
from ..result import RunDiagnostics, RunResult, quaternion_to_matrix
from ..scene import CylinderWall, MeshWall, PlaneWall, RectangleWall, Scene
from .clock import (PHASE_NAMES, TM_ADVANCE, TM_BODIES, TM_COLUMNS, TM_FORCES, TM_NEAR, TM_REACTIONS,
                    TM_REBALANCE, TM_REBUILD, TM_WALLS_UPDATE, cycles)
from .forces import MAXC, contact_forces_par, contact_forces_ser, triangle_planes
from .integrate import bodies_par, bodies_ser, update_walls, wall_pose
from .kernels import beta_from_restitution, effective_moduli
from . import presets
from .neighbours import (bin_spheres, build_pairs_par, build_pairs_ser, build_wall_candidates, chunk_bounds,
                         fill_near, grid_setup, near_threshold, pair_gaps, segment_work, transfer_history)

KERNEL_VERSION = "3"
"""Bumped whenever the engine's results change (physics, arithmetic, packing, chunking), so that a
campaign store never reuses a run made under another meaning; part of :meth:`NumbaBackend.version`."""

PARALLEL_MIN_SPHERES = 600
#: work chunks of a scene with at least PARALLEL_MIN_SPHERES spheres, whatever the thread count
#: (threads beyond this number find no work)
PARALLEL_CHUNKS = 8
_CAUSES = {1: "nan", 2: "left_domain", 3: "overlap"}

# fp layout
FP_DT, FP_MAXOV, FP_GX, FP_SKIN = 0, 1, 2, 11
FP_DOM_LO, FP_DOM_HI = 5, 8
FP_PREDICT = 12  # 1.0: contact velocities predicted at the end of the step; 0.0: mid-step (LIGGGHTS)
FP_COUPLES = 13  # 1.0: edem-rvd's rolling couples (buf_r) are applied, limited, in the kick
FP_THREADS = 14  # threads of the run (numba.set_num_threads): chooses how, never what, is computed
FP_NEAR = 15     # gap threshold of the pairs the force loop visits (neighbours.fill_near)
N_FP = 16


# --------------------------------------------------------------------------------------
# njit driver
# --------------------------------------------------------------------------------------


@njit(cache=True)
def _rebuild(S, W, NL, b_first, n_chunks, fp):
    """New neighbour lists (sphere pairs, sphere -> wall candidates) with histories carried over."""
    s_body, s_loc, s_rad, s_mat, s_pos, s_ref = S
    w_kind, w_p, w_n, w_r, w_len = W[0], W[4], W[5], W[6], W[7]
    verts, verts_ref, tris, w_tr, brute, tr_ref = W[10], W[11], W[12], W[17], W[23], W[24]
    p_i, p_j, p_key, p_h, p_seg, p_chunk, m_start, m_tri, b_chunk, p_touch, p_flag, p_gap, p_near = NL
    skin = fp[FP_SKIN]
    rmax = 0.0
    rmin = 1e300
    for s in range(s_rad.shape[0]):
        rmax = max(rmax, s_rad[s])
        rmin = min(rmin, s_rad[s])
    cell_min = max(2.0 * rmax + skin, 2.5 * rmin)
    n_s = s_pos.shape[0]
    lo, cell, nx, ny, nz = grid_setup(s_pos, cell_min, max(64, 4 * n_s))
    cs, items = bin_spheres(s_pos, lo, cell, nx, ny, nz)
    if n_chunks > 1 and fp[FP_THREADS] > 1.0:
        # the same lists as the serial build (body by body, in body order), the bodies shared
        # out among the threads in ranges
        pi, pj, key, seg = build_pairs_par(s_pos, s_rad, s_body, b_first, skin, lo, cell, nx, ny, nz, cs, items,
                                          p_i.shape[0] + p_i.shape[0] // 4 + 64, n_chunks,
                                          int(fp[FP_THREADS]))
    else:
        pi, pj, key, seg = build_pairs_ser(s_pos, s_rad, s_body, b_first, skin, lo, cell, nx, ny, nz, cs, items,
                                          p_i.shape[0] + p_i.shape[0] // 4 + 64)
    h, flag = transfer_history(p_key, p_i, p_j, p_h, key, pi, pj)
    pch = chunk_bounds(segment_work(seg, pi, pj, s_pos, s_rad), n_chunks) if n_chunks > 1 else chunk_bounds(seg, 1)
    ms, mt = build_wall_candidates(s_pos, s_rad, skin, w_kind, w_p, w_n, w_r, w_len, brute, verts, tris, W[21],
                                   lo, cell, nx, ny, nz, cs, items)
    s_ref[:, :] = s_pos
    verts_ref[:, :] = verts
    tr_ref[:, :] = w_tr
    gap = pair_gaps(pi, pj, s_pos, s_rad)
    near = np.empty(pi.shape[0], np.int32)
    fp[FP_NEAR] = near_threshold(0.0, skin)
    fill_near(gap, flag, fp[FP_NEAR], near)
    return (pi, pj, key, h, seg, pch, ms, mt, b_chunk, np.empty(pi.shape[0], np.int32), flag, gap, near)


@njit(cache=True)
def _forces(B, S, W, MV, C, BUF, NL, P, TM):
    """Sphere-sphere and sphere-wall forces into the chunk buffers (one parallel launch for
    both when there are several chunks), then the wall reactions; cycle counts into ``TM``
    (:mod:`.clock`)."""
    b_pos, b_vel, b_q, b_L, b_w, b_mass, b_inertia, b_iso, b_first, b_f, b_t, b_m, b_cmax, b_vp, b_wp, b_r, b_wq = B
    s_body, s_loc, s_rad, s_mat, s_pos, s_ref = S
    (w_kind, w_mat, w_p0, w_n0, w_p, w_n, w_r, w_len, w_vfirst, verts0, verts, verts_ref, tris, tri_wall,
     moving, w_active, w_rot, w_tr, w_r0, w_t0, tmp, tri_n, tri_plane, brute, tr_ref) = W
    mv_kind, mv_vel, mv_apt, mv_axis, mv_omega, mv_rate, mv_t, mv_list = MV
    sl_wall, sl_n, sl_h, c_wall, c_n, c_d, c_p, c_face, c_slot, c_cnt, c_hint, wcount, b_whist = C
    buf_f, buf_t, buf_m, buf_w, wall_f, buf_r = BUF
    p_i, p_j, p_key, p_h, p_seg, p_chunk, m_start, m_tri, b_chunk, p_touch, p_flag, p_gap, p_near = NL
    pair_tab, ip, fp, err = P
    has_walls = w_kind.shape[0] > 0
    if p_chunk.shape[0] > 2:
        contact_forces_par(p_chunk, p_seg, p_i, p_j, p_key, p_h, p_touch, p_flag, p_near, s_pos, s_rad, s_mat, s_body,
                           b_pos, b_vp, b_wp, b_mass, has_walls, b_chunk, b_first,
                           w_kind, w_mat, w_p, w_n, w_r, w_len, verts, tris, tri_wall, tri_n, tri_plane, m_start, m_tri, mv_list,
                           mv_vel, mv_omega, mv_apt, w_active,
                           sl_wall, sl_n, sl_h, c_wall, c_n, c_d, c_p, c_face, c_slot, c_cnt, c_hint, wcount, b_whist,
                           pair_tab, ip, fp, buf_f, buf_t, buf_m, buf_r, b_wq, buf_w, err, TM)
    else:
        contact_forces_ser(p_chunk, p_seg, p_i, p_j, p_key, p_h, p_touch, p_flag, p_near, s_pos, s_rad, s_mat, s_body,
                           b_pos, b_vp, b_wp, b_mass, has_walls, b_chunk, b_first,
                           w_kind, w_mat, w_p, w_n, w_r, w_len, verts, tris, tri_wall, tri_n, tri_plane, m_start, m_tri, mv_list,
                           mv_vel, mv_omega, mv_apt, w_active,
                           sl_wall, sl_n, sl_h, c_wall, c_n, c_d, c_p, c_face, c_slot, c_cnt, c_hint, wcount, b_whist,
                           pair_tab, ip, fp, buf_f, buf_t, buf_m, buf_r, b_wq, buf_w, err, TM)
    t0 = cycles()
    for w in range(wall_f.shape[0]):
        for k in range(3):
            v = 0.0
            for c in range(buf_w.shape[0]):
                v += buf_w[c, w, k]
                buf_w[c, w, k] = 0.0
            wall_f[w, k] = v
    TM[TM.shape[0] - 1, TM_REACTIONS] += cycles() - t0


@njit(cache=True)
def _bodies(n_kick, reduce, h, do_drift, dt, B, S, BUF, P, NL):
    b_pos, b_vel, b_q, b_L, b_w, b_mass, b_inertia, b_iso, b_first, b_f, b_t, b_m, b_cmax, b_vp, b_wp, b_r, b_wq = B
    s_body, s_loc, s_rad, s_mat, s_pos, s_ref = S
    buf_f, buf_t, buf_m, buf_w, wall_f, buf_r = BUF
    pair_tab, ip, fp, err = P
    if NL[8].shape[0] > 2:
        return bodies_par(NL[8], b_cmax, n_kick, reduce, h, do_drift, dt, b_pos, b_vel, b_q, b_L, b_w, b_mass,
                          b_inertia, b_iso, b_first, s_loc, s_pos, s_ref, b_f, b_t, b_m, b_vp, b_wp, b_r, b_wq,
                          buf_f, buf_t, buf_m, buf_r, fp, err)
    return bodies_ser(NL[8], b_cmax, n_kick, reduce, h, do_drift, dt, b_pos, b_vel, b_q, b_L, b_w, b_mass,
                      b_inertia, b_iso, b_first, s_loc, s_pos, s_ref, b_f, b_t, b_m, b_vp, b_wp, b_r, b_wq,
                      buf_f, buf_t, buf_m, buf_r, fp, err)


@njit(cache=True)
def rebuild(B, S, W, NL, P, n_chunks):
    """Neighbour lists for the current state (start of a run or of a stage)."""
    return _rebuild(S, W, NL, B[8], n_chunks, P[2])


@njit(cache=True)
def prime(B, S, W, MV, C, BUF, NL, P, n_chunks, TM):
    """Build the neighbour lists and evaluate the forces of the initial state."""
    NL = _rebuild(S, W, NL, B[8], n_chunks, P[2])
    _forces(B, S, W, MV, C, BUF, NL, P, TM)
    _bodies(1, True, 0.0, False, 0.0, B, S, BUF, P, NL)
    return NL


@njit(cache=True)
def advance(n_steps, step, stage_step0, B, S, W, MV, C, BUF, NL, P, n_chunks, TM):
    """Advance ``n_steps`` time steps.  Returns ``(step, n_rebuilds, NL)``; stops early with
    ``P[3][0] != 0`` (error code) when the run diverges.

    ``n_chunks > 1`` runs the parallel kernels (``prange`` over the chunks), 1 the serial ones.
    ``TM`` (uint64, :mod:`.clock`) accumulates the cycles of each phase; reading the counter
    changes no arithmetic.

    Velocity Verlet: the closing half kick of a step and the opening half kick of the next
    are done in the same pass over the bodies as the next drift; the block starts and ends
    with a half kick, so that positions and velocities are synchronous between calls
    (records, checks).  Results do not depend on how a run is cut into blocks.
    """
    (w_kind, w_mat, w_p0, w_n0, w_p, w_n, w_r, w_len, w_vfirst, verts0, verts, verts_ref, tris, tri_wall,
     moving, w_active, w_rot, w_tr, w_r0, w_t0, tmp, tri_n, tri_plane, brute, tr_ref) = W
    mv_kind, mv_vel, mv_apt, mv_axis, mv_omega, mv_rate, mv_t, mv_list = MV
    fp = P[2]
    err = P[3]
    dt = fp[FP_DT]
    skin = fp[FP_SKIN]
    g = TM.shape[0] - 1
    n_rebuilds = 0
    if n_steps <= 0:
        return step, n_rebuilds, NL
    t_start = cycles()
    ds = _bodies(1, False, 0.5 * dt, True, dt, B, S, BUF, P, NL)
    t0 = cycles()
    TM[g, TM_BODIES] += t0 - t_start
    for k in range(n_steps):
        step += 1
        tau = (step - stage_step0) * dt
        dw = update_walls(tau, moving, brute, tr_ref, w_kind, w_p0, w_n0, w_p, w_n, w_vfirst, verts0, verts, verts_ref,
                          tris, tri_wall, tri_n,
                          mv_kind, mv_vel, mv_apt, mv_axis, mv_rate, mv_t, w_r0, w_t0, w_rot, w_tr, w_active, tmp)
        t1 = cycles()
        TM[g, TM_WALLS_UPDATE] += t1 - t0
        if 2.0 * ds > skin or ds + dw > skin:
            NL = _rebuild(S, W, NL, B[8], n_chunks, fp)
            n_rebuilds += 1
            t2 = cycles()
            TM[g, TM_REBUILD] += t2 - t1
        else:
            if n_chunks > 1 and step % 128 == 0:
                # contacts form and break between rebuilds: rebalance the pair chunks
                pch = chunk_bounds(segment_work(NL[4], NL[0], NL[1], S[4], S[2]), n_chunks)
                NL = (NL[0], NL[1], NL[2], NL[3], NL[4], pch, NL[6], NL[7], NL[8], NL[9], NL[10], NL[11], NL[12])
                t2 = cycles()
                TM[g, TM_REBALANCE] += t2 - t1
            else:
                t2 = t1
            thr = near_threshold(ds, skin)
            if thr > fp[FP_NEAR]:
                # the spheres have moved far enough for pairs beyond the threshold to touch
                fp[FP_NEAR] = thr
                fill_near(NL[11], NL[10], fp[FP_NEAR], NL[12])
                t3 = cycles()
                TM[g, TM_NEAR] += t3 - t2
                t2 = t3
        _forces(B, S, W, MV, C, BUF, NL, P, TM)
        t3 = cycles()
        TM[g, TM_FORCES] += t3 - t2
        if err[0] != 0 or k == n_steps - 1:
            _bodies(1, True, 0.5 * dt, False, 0.0, B, S, BUF, P, NL)
            t0 = cycles()
            TM[g, TM_BODIES] += t0 - t3
            if err[0] != 0:
                err[1] = step
            break
        ds = _bodies(2, True, 0.5 * dt, True, dt, B, S, BUF, P, NL)
        t0 = cycles()
        TM[g, TM_BODIES] += t0 - t3
        if err[0] != 0:
            err[1] = step + 1
            break
    TM[g, TM_ADVANCE] += cycles() - t_start
    return step, n_rebuilds, NL


# one driver for both: n_chunks selects the serial or parallel kernels (kept names)
rebuild_ser = rebuild_par = rebuild
prime_ser = prime_par = prime
advance_ser = advance_par = advance


def _threading_layer() -> str | None:
    """Numba's threading layer in this process (``omp``, ``tbb``, ``workqueue``), or None before
    its first parallel launch (a run of fewer than PARALLEL_MIN_SPHERES spheres makes none)."""
    try:
        return numba.threading_layer()
    except ValueError:
        return None


# --------------------------------------------------------------------------------------
# the backend
# --------------------------------------------------------------------------------------


class NumbaBackend:
    """Built-in DEM engine (Hertz-Mindlin no slip, multi-sphere bodies; contact-model presets).

    Parameters
    ----------
    threads : int, optional
        Numba threads (``numba.set_num_threads``); default all.  Scenes of fewer than
        ``PARALLEL_MIN_SPHERES`` (600) spheres run the serial kernels; larger ones run their
        ``PARALLEL_CHUNKS`` work chunks on these threads (one thread runs them in turn), the
        same bits for any count.  The threading layer: :mod:`backends.numba_engine`.  On
        several threads a guard (:class:`_ThreadGuard`) drops the run to one thread while two
        do not pay (another busy process on the cores) and takes them back when they do;
        ``diagnostics.extra["thread_guard"]`` says what it did.
    rolling_arm : {"com_distance", "perpendicular", "reduced_radius"}, optional
        Lever arm of the rolling torque; default: the preset's.  ``"com_distance"``: distance
        from the contact point to the body's centre of mass (EDEM, BRIEF §2);
        ``"perpendicular"``: that distance measured perpendicular to the body's angular velocity
        (the cylinder radius for a straw rolling about its axis); both with ``contact_model="edem"``
        only.  ``"reduced_radius"``: ``R*`` of the two spheres (the other presets, which accept
        nothing else).
    neighbour_skin_fraction : float
        Verlet skin as a fraction of the smallest sphere diameter.
    progress_min_seconds : float
        Show a progress bar (stderr is a terminal) only for runs expected to take longer, s.
    clamp_normal_force : bool, optional
        Clamp the total normal force at >= 0; default: the preset's (off: the clamp raises the
        rebound above the input restitution, module docstring).  The LIGGGHTS presets accept
        only False (LIGGGHTS' default, ``limitForce off``).
    contact_model : {"edem", "edem-rvd", "liggghts-cdt", "liggghts-epsd2"}
        The preset of modelling choices (rolling law and arm, twist, damping of simultaneous
        contacts, tangential law, contact velocities): :mod:`.presets` and README "Physics".
        ``"edem"`` is the engine's original behaviour, bit for bit.

    Raises
    ------
    straw_errors.ConfigError
        An unknown preset, or a ``rolling_arm`` / ``clamp_normal_force`` the preset does not accept.
    """

    name = "numba"

    def __init__(self, threads: int | None = None, rolling_arm: str | None = None,
                 neighbour_skin_fraction: float = 0.3, progress_min_seconds: float = 3.0,
                 clamp_normal_force: bool | None = None, contact_model: str = presets.DEFAULT_CONTACT_MODEL):
        self.threads = threads
        self.neighbour_skin_fraction = neighbour_skin_fraction
        self.progress_min_seconds = progress_min_seconds
        self.contact_model = contact_model
        # the preset fills in the arm and the clamp (and refuses values it does not accept)
        _, self.rolling_arm, self.clamp_normal_force = presets.resolve(contact_model, rolling_arm,
                                                                       clamp_normal_force)

    @property
    def preset(self) -> presets.ContactModel:
        """The :class:`~.presets.ContactModel` this backend runs."""
        return presets.resolve(self.contact_model, self.rolling_arm, self.clamp_normal_force)[0]

    def version(self) -> str:
        """``numba-engine <KERNEL_VERSION> (numba <version>)``; presets other than the default add
        ``; contact model <name> r<revision>`` (so a store never mixes them)."""
        base = f"numba-engine {KERNEL_VERSION} (numba {numba.__version__}"
        cm = self.preset
        if cm.name == presets.DEFAULT_CONTACT_MODEL:
            return base + ")"
        return base + f"; contact model {cm.name} r{cm.revision})"

    def available(self) -> bool:
        return True

    def __repr__(self) -> str:
        return (f"NumbaBackend(threads={self.threads!r}, contact_model={self.contact_model!r}, "
                f"rolling_arm={self.rolling_arm!r}, neighbour_skin_fraction={self.neighbour_skin_fraction!r})")

    # ---------------------------------------------------------------------------------
    def _validate(self) -> None:
        if self.threads is not None and (isinstance(self.threads, bool) or not isinstance(self.threads, int)
                                         or self.threads < 1):
            raise SceneError(f"The 'threads' parameter of NumbaBackend must be an int >= 1 or None. "
                             f"Got {self.threads!r} instead.")
        presets.resolve(self.contact_model, self.rolling_arm, self.clamp_normal_force)
        if not (isinstance(self.neighbour_skin_fraction, (int, float)) and 0 < self.neighbour_skin_fraction <= 5):
            raise SceneError(f"The 'neighbour_skin_fraction' parameter of NumbaBackend must be a float in (0, 5]. "
                             f"Got {self.neighbour_skin_fraction!r} instead.")

    def run(self, scene: Scene, *, progress: bool | None = None) -> RunResult:
        """Run ``scene``; see :class:`backends.base.Backend`."""
        self._validate()
        scene.validate()
        t_wall0 = time.perf_counter()
        n_max = numba.config.NUMBA_NUM_THREADS
        threads = n_max if self.threads is None else min(self.threads, n_max)
        numba.set_num_threads(threads)
        from ..insertion import realize_bodies

        bodies = realize_bodies(scene)
        st = _pack(scene, bodies, self, threads)
        run = _Run(scene, bodies, st, self, progress)
        result = run.execute()
        result.diagnostics.wall_time_s = time.perf_counter() - t_wall0
        return result


# --------------------------------------------------------------------------------------
# packing
# --------------------------------------------------------------------------------------


class _State:
    pass


def _pack(scene: Scene, bodies, backend: NumbaBackend, threads: int) -> _State:
    st = _State()
    mats = sorted(scene.materials)
    mat_id = {m: k for k, m in enumerate(mats)}
    n_m = len(mats)
    pair_tab = np.full((n_m, n_m, 6), np.nan)
    for a in mats:
        for b in mats:
            key = (a, b) if a <= b else (b, a)
            if key not in scene.contacts:
                continue
            cp = scene.contacts[key]
            ma, mb = scene.materials[a], scene.materials[b]
            e_star, g_star = effective_moduli(ma.poisson, ma.youngs_modulus_pa, mb.poisson, mb.youngs_modulus_pa)
            pair_tab[mat_id[a], mat_id[b]] = (e_star, g_star, beta_from_restitution(cp.restitution),
                                              cp.static_friction, cp.rolling_friction, math.sqrt(4 * g_star / e_star))
    # bodies and spheres
    n_b = len(bodies)
    b_pos = np.zeros((n_b, 3)); b_vel = np.zeros((n_b, 3)); b_q = np.zeros((n_b, 4))
    b_L = np.zeros((n_b, 3)); b_w = np.zeros((n_b, 3)); b_mass = np.zeros(n_b)
    # principal moments (0-2), their inverses (3-5) and the free rotor's half-angle rates (6-8, below)
    b_inertia = np.zeros((n_b, 9))
    b_iso = np.zeros(n_b, np.int8); b_first = np.zeros(n_b + 1, np.int64)
    s_loc, s_rad, s_mat, s_body = [], [], [], []
    for k, body in enumerate(bodies):
        t = scene.templates[body.template]
        q = np.asarray(body.quaternion, float)
        nq = detmath.norm3(q) if np.all(np.isfinite(q)) else math.nan
        if not (np.all(np.isfinite(q)) and nq > 0):
            raise SceneError(f"Body {k}: the quaternion must be finite and non-zero. Got {body.quaternion!r}.")
        q = q / nq
        b_pos[k] = body.position_m
        b_vel[k] = body.velocity_m_s
        b_q[k] = q
        b_mass[k] = t.mass_kg
        b_inertia[k, :3] = t.inertia_kg_m2
        # 0 general body, 1 isotropic inertia, 2 one sphere at the centre of mass
        iso = bool(np.ptp(t.inertia_kg_m2) <= 1e-12 * t.inertia_kg_m2.max())
        b_iso[k] = 2 if (iso and t.n_spheres == 1 and not np.any(t.centres_m)) else int(iso)
        rot = quaternion_to_matrix(q)
        w = np.asarray(body.angular_velocity_rad_s, float)
        b_L[k] = detmath.matvec3(rot, t.inertia_kg_m2 * detmath.matvec3(rot.T, w))
        b_w[k] = w
        b_first[k + 1] = b_first[k] + t.n_spheres
        s_loc.append(t.centres_m)
        s_rad.append(t.radii_m)
        s_mat.append(np.full(t.n_spheres, mat_id[t.material], np.int64))
        s_body.append(np.full(t.n_spheres, k, np.int64))
    n_s = int(b_first[-1])
    # the neighbour lists hold sphere indices as int32 and sort a body's pairs by the integer
    # (body of j, place of i in its body, j), below n_bodies x spheres of the largest body x n_s
    m_max = int(np.max(np.diff(b_first))) if n_b else 0
    if n_s >= 2**31 or n_b * m_max * max(n_s, 1) >= 2**62:
        raise SceneError(f"The scene has {n_b} bodies and {n_s} spheres (up to {m_max} in one body); the "
                         f"built-in engine accepts fewer than 2**31 spheres and n_bodies x spheres of the "
                         f"largest body x n_spheres below 2**62.")
    s_loc = np.vstack(s_loc) if n_s else np.zeros((0, 3))
    s_rad = np.concatenate(s_rad) if n_s else np.zeros(0)
    s_mat = np.concatenate(s_mat) if n_s else np.zeros(0, np.int64)
    s_body = np.concatenate(s_body) if n_s else np.zeros(0, np.int64)
    s_pos = np.zeros((n_s, 3))
    for k in range(n_b):
        rot = quaternion_to_matrix(b_q[k])
        sl = slice(b_first[k], b_first[k + 1])
        s_pos[sl] = b_pos[k] + detmath.rotate_rows(s_loc[sl], rot)
    s_ref = s_pos.copy()
    # walls
    n_w = len(scene.walls)
    w_kind = np.zeros(n_w, np.int64); w_mat = np.zeros(n_w, np.int64)
    w_p0 = np.zeros((n_w, 3)); w_n0 = np.zeros((n_w, 3)); w_r = np.zeros(n_w); w_len = np.zeros(n_w)
    w_vfirst = np.zeros(n_w + 1, np.int64)
    verts0, tris, tri_wall = [], [], []
    for k, wall in enumerate(scene.walls):
        w_mat[k] = mat_id[wall.material]
        nv = 0
        if isinstance(wall, PlaneWall):
            n = np.asarray(wall.normal, float)
            if not detmath.norm3(n) > 0:
                raise SceneError(f"Wall {wall.name!r}: the normal must be non-zero.")
            w_kind[k] = 0
            w_p0[k] = wall.point_m
            w_n0[k] = n / detmath.norm3(n)
        elif isinstance(wall, CylinderWall):
            a = np.asarray(wall.axis, float)
            if not (detmath.norm3(a) > 0 and wall.radius_m > 0 and wall.length_m > 0):
                raise SceneError(f"Wall {wall.name!r}: a cylinder needs a non-zero axis, radius and length.")
            w_kind[k] = 1
            w_p0[k] = wall.base_m
            w_n0[k] = a / detmath.norm3(a)
            w_r[k] = wall.radius_m
            w_len[k] = wall.length_m
        elif isinstance(wall, (RectangleWall, MeshWall)):
            mesh = wall.to_mesh()
            w_kind[k] = 2
            off = sum(len(v) for v in verts0)
            verts0.append(mesh.vertices_m)
            tris.append(mesh.triangles + off)
            tri_wall.append(np.full(len(mesh.triangles), k, np.int64))
            nv = len(mesh.vertices_m)
        else:
            raise SceneError(f"Wall {getattr(wall, 'name', wall)!r}: unknown wall kind {type(wall).__name__}.")
        w_vfirst[k + 1] = w_vfirst[k] + nv
    verts0 = np.vstack(verts0) if verts0 else np.zeros((0, 3))
    tris = np.vstack(tris).astype(np.int64) if tris else np.zeros((0, 3), np.int64)
    tri_wall = np.concatenate(tri_wall) if tri_wall else np.zeros(0, np.int64)
    st.W = [w_kind, w_mat, w_p0, w_n0, w_p0.copy(), w_n0.copy(), w_r, w_len, w_vfirst, verts0, verts0.copy(),
            verts0.copy(), tris, tri_wall, np.zeros(n_w, np.bool_), np.zeros(n_w, np.bool_),
            np.tile(np.eye(3), (n_w, 1, 1)), np.zeros((n_w, 3)), np.tile(np.eye(3), (n_w, 1, 1)),
            np.zeros((n_w, 3)), np.zeros((3, 3)), *triangle_planes(verts0, tris, tri_wall),
            np.zeros(n_w, np.bool_), np.zeros((n_w, 3))]
    # motions (filled per stage)
    st.MV = [np.zeros(n_w, np.int64), np.zeros((n_w, 3)), np.zeros((n_w, 3)), np.zeros((n_w, 3)),
             np.zeros((n_w, 3)), np.zeros(n_w), np.zeros((n_w, 2)), np.zeros(0, np.int64)]
    # the chunk count is a property of the scene, not of the machine: the same scene gives the
    # same bits on any number of threads (the chunks' buffers are summed in chunk order)
    parallel = n_s >= PARALLEL_MIN_SPHERES
    n_chunks = PARALLEL_CHUNKS if parallel else 1
    st.par = parallel
    st.n_chunks = n_chunks
    st.threads = threads
    b_f = np.zeros((n_b, 3)); b_t = np.zeros((n_b, 3)); b_m = np.zeros(n_b); b_r = np.zeros((n_b, 3))
    st.B = (b_pos, b_vel, b_q, b_L, b_w, b_mass, b_inertia, b_iso, b_first, b_f, b_t, b_m, np.zeros(n_chunks),
            b_vel.copy(), b_w.copy(), b_r, b_w.copy())
    st.S = (s_body, s_loc, s_rad, s_mat, s_pos, s_ref)
    cm, arm, clamp = presets.resolve(backend.contact_model, backend.rolling_arm, backend.clamp_normal_force)
    # contact histories: the tangential displacement; epsd2 keeps its rolling torque beside it
    n_hist = 6 if cm.rolling_law == "epsd2" else 3
    st.C = (np.full((n_s, MAXC), -1, np.int64), np.zeros((n_s, MAXC, 3)), np.zeros((n_s, MAXC, n_hist)),
            np.zeros((n_s, MAXC), np.int64), np.zeros((n_s, MAXC, 3)), np.zeros((n_s, MAXC)),
            np.zeros((n_s, MAXC, 3)), np.zeros((n_s, MAXC), np.bool_), np.zeros((n_s, MAXC), np.int64),
            np.zeros(n_s, np.int64), np.full(n_s, -1, np.int64), np.zeros((n_chunks, max(n_w, 1)), np.int64),
            np.zeros(n_b, np.uint8))
    if n_chunks == 1:  # serial: the force buffers are the body force arrays themselves
        bufs = (b_f.reshape(1, n_b, 3), b_t.reshape(1, n_b, 3), b_m.reshape(1, n_b))
        buf_r = b_r.reshape(1, n_b, 3)
    else:
        bufs = (np.zeros((n_chunks, n_b, 3)), np.zeros((n_chunks, n_b, 3)), np.zeros((n_chunks, n_b)))
        buf_r = np.zeros((n_chunks, n_b, 3))
    st.BUF = bufs + (np.zeros((n_chunks, n_w, 3)), np.zeros((n_w, 3)), buf_r)
    st.TM = np.zeros((n_chunks + 1, TM_COLUMNS), np.uint64)   # cycle counts per phase (.clock)
    b_chunk = chunk_bounds(b_first, n_chunks)
    z = np.zeros(0, np.int64)
    z32 = np.zeros(0, np.int32)  # sphere indices of the pair list (less memory traffic per step)
    st.NL = (z32, z32.copy(), z.copy(), np.zeros((0, n_hist)), np.zeros(1, np.int64), np.zeros(n_chunks + 1, np.int64),
             np.zeros(n_s + 1, np.int64), z.copy(), b_chunk, z32.copy(), np.zeros(0, np.uint8), np.zeros(0),
             z32.copy())
    rmin = float(s_rad.min()) if n_s else 1.0
    fp = np.zeros(N_FP)
    fp[FP_DT] = scene.resolved_timestep_s()
    # constants of the body update, computed once as it would compute them (the same bits):
    # 1/I for the world inverse inertia, (dt/4)/I_x, (dt/4)/I_y, (dt/2)/I_z for the free rotor
    b_inertia[:, 3:6] = 1.0 / b_inertia[:, :3]
    b_inertia[:, 6] = 0.25 * fp[FP_DT] / b_inertia[:, 0]
    b_inertia[:, 7] = 0.25 * fp[FP_DT] / b_inertia[:, 1]
    b_inertia[:, 8] = 0.5 * fp[FP_DT] / b_inertia[:, 2]
    fp[FP_THREADS] = threads
    fp[FP_MAXOV] = scene.max_overlap_fraction
    fp[FP_GX:FP_GX + 3] = scene.gravity_m_s2
    fp[FP_DOM_LO:FP_DOM_LO + 3] = scene.domain_lo_m
    fp[FP_DOM_HI:FP_DOM_HI + 3] = scene.domain_hi_m
    fp[FP_SKIN] = backend.neighbour_skin_fraction * 2.0 * rmin
    fp[FP_PREDICT] = 1.0 if cm.contact_velocity == "predicted" else 0.0
    fp[FP_COUPLES] = 1.0 if cm.rolling_law == "edem-rvd" else 0.0
    # integer codes of the preset (forces.IP_*)
    ip = np.array([presets.ARM_CODES[arm], int(clamp), presets.ROLL_CODES[cm.rolling_law],
                   int(cm.damping == "body"), int(cm.tangential == "liggghts")], np.int64)
    st.P = (pair_tab, ip, fp, np.zeros(4, np.int64))
    st.n_b, st.n_s, st.n_w = n_b, n_s, n_w
    st.mats = mats
    return st


# --------------------------------------------------------------------------------------
# the run: stages, records, checks
# --------------------------------------------------------------------------------------


class _ThreadGuard:
    """The thread count of each block of steps of a run on several threads.

    Two threads pay for a pile only while both cores are free for it.  When another busy
    process shares them, every barrier of a step's two parallel loops waits for a thread that
    is not scheduled: two quick piles side by side, each on two threads with OpenMP's bounded
    spinning, took 95 s each against 24 s with passive waits (package docstring).  The guard
    runs one block in a while on the other count (one thread while on the full count, and back)
    and compares its time per step with the median of the last ``window`` blocks on the count in
    use: one thread must be faster than ``drop_ratio`` times that median, the full count faster
    by ``back_margin``, in ``votes`` probes in a row (a second probe follows ``confirm_after``
    blocks after a first success), before the run changes count.  Probes come ``first_probe``
    blocks into the run, then after ``probe_every`` blocks, the interval doubling up to
    ``probe_max`` while the probes confirm the count in use.  Blocks shorter than ``min_steps``
    are not timed.  What is computed does not depend on it: a run gives the same bits on any
    thread count.
    """

    def __init__(self, threads: int, first_probe: int = 3, probe_every: int = 8, probe_max: int = 64,
                 drop_ratio: float = 0.9, back_margin: float = 1.1, votes: int = 2, confirm_after: int = 2,
                 window: int = 5, min_steps: int = 32):
        self.full = int(threads)
        self.current = self.full
        self.probe_every, self.probe_max = probe_every, probe_max
        self.drop_ratio, self.back_margin = drop_ratio, back_margin
        self.votes_needed, self.confirm_after = votes, confirm_after
        self.window, self.min_steps = window, min_steps
        self.interval = probe_every
        self.next_probe = first_probe
        self.n_blocks = 0           # timed blocks
        self.probing = False
        self.votes = 0
        self.recent: dict[int, list] = {self.full: [], 1: []}   # seconds a step, last blocks per count
        self.blocks = {self.full: 0, 1: 0}
        self.switches = 0

    def threads(self, steps: int) -> int:
        """The thread count of the next block, of ``steps`` steps."""
        self.probing = (self.full > 1 and steps >= self.min_steps and self.n_blocks >= self.next_probe
                        and len(self.recent[self.current]) >= min(3, self.window))
        if self.probing:
            return 1 if self.current == self.full else self.full
        return self.current

    def observe(self, threads: int, seconds: float, steps: int) -> None:
        """Record a block: its thread count, wall time and steps."""
        self.blocks[threads] = self.blocks.get(threads, 0) + 1
        if steps < self.min_steps:
            self.probing = False
            return
        per_step = seconds / steps
        self.n_blocks += 1
        if self.probing:
            self.probing = False
            ref = sorted(self.recent[self.current])[len(self.recent[self.current]) // 2]
            faster = (per_step < self.drop_ratio * ref if threads == 1 else per_step * self.back_margin < ref)
            self.votes = self.votes + 1 if faster else 0
            if self.votes >= self.votes_needed:
                self.current = threads
                self.switches += 1
                self.votes = 0
                self.interval = self.probe_every
                self.recent[threads] = []
                self.next_probe = self.n_blocks + self.interval
            elif self.votes:
                self.next_probe = self.n_blocks + self.confirm_after
            else:
                self.interval = min(2 * self.interval, self.probe_max)
                self.next_probe = self.n_blocks + self.interval
            return
        r = self.recent[threads]
        r.append(per_step)
        del r[:-self.window]

    def summary(self) -> dict:
        return {"full": self.full, "blocks": {str(k): v for k, v in sorted(self.blocks.items())},
                "switches": self.switches, "final": self.current}


class _Run:
    def __init__(self, scene: Scene, bodies, st: _State, backend: NumbaBackend, progress):
        self.scene, self.bodies, self.st, self.backend = scene, bodies, st, backend
        self.progress = progress
        self.dt = float(st.P[2][FP_DT])
        self.step = 0
        self.frames = []  # (t, pos, quat, vel, omega, wall forces)
        self.energy = []
        self.n_rebuilds = 0
        self.vtk = None
        self.vtk_index = 0
        self._wall_meshes = None
        self._vtk_last_step = -1
        self.advance_wall_s = 0.0       # wall-clock time inside the compiled step loop
        self.guard = None               # _ThreadGuard of a run on several threads
        self.py_s = {"recording": 0.0, "at_rest_checks": 0.0, "vtk": 0.0, "stage_setup": 0.0}

    # -- helpers ---------------------------------------------------------------------
    def phase_seconds(self) -> dict:
        """Where the run's time went (:mod:`.clock`): seconds per phase of the compiled step loop
        (ticks converted by this run's ratio of wall-clock time to ticks of the loop) and of the
        Python between its calls.  ``sphere_sphere`` and ``sphere_wall`` are CPU seconds summed
        over the work chunks (one thread: wall-clock seconds; several: more than their share of
        ``contacts``, the wall-clock time of the contact pass, wall reactions included).  None
        where the processor has no counter."""
        tm = self.st.TM
        g = tm.shape[0] - 1
        ticks = float(tm[g, TM_ADVANCE])
        out = {k: round(v, 6) for k, v in self.py_s.items()}
        out["compiled_loop"] = round(self.advance_wall_s, 6)
        if not ticks > 0:
            return {**out, **{n: None for n in PHASE_NAMES.values()}, "contacts": None, "other_compiled": None}
        sec = self.advance_wall_s / ticks
        for col, name in PHASE_NAMES.items():
            v = float(tm[:g, col].sum()) if col < TM_WALLS_UPDATE else float(tm[g, col])
            out[name] = round(v * sec, 6)
        out["contacts"] = round(float(tm[g, TM_FORCES]) * sec, 6)
        inner = sum(float(tm[g, c]) for c in (TM_WALLS_UPDATE, TM_REBUILD, TM_REBALANCE, TM_NEAR, TM_FORCES,
                                               TM_BODIES))
        out["other_compiled"] = round(max(ticks - inner, 0.0) * sec, 6)
        return out

    def kinetic_energy(self) -> float:
        b_pos, b_vel, b_q, b_L, b_w, b_mass = self.st.B[:6]
        return float(0.5 * np.sum(b_mass * np.sum(b_vel * b_vel, 1)) + 0.5 * np.sum(b_w * b_L))

    def record_frame(self) -> None:
        t0 = time.perf_counter()
        b_pos, b_vel, b_q, b_L, b_w = self.st.B[:5]
        t = self.step * self.dt
        if self.frames and self.frames[-1][0] == t:
            return
        self.frames.append((t, b_pos.copy(), b_q.copy(), b_vel.copy(), b_w.copy(), self.st.BUF[4].copy()))
        if self.scene.record.kinetic_energy:
            self.energy.append((t, self.kinetic_energy()))
        self.py_s["recording"] += time.perf_counter() - t0

    def write_vtk(self) -> None:
        if self.vtk is None:
            return
        t0 = time.perf_counter()
        b_pos, b_vel = self.st.B[0], self.st.B[1]
        s_body, s_rad, s_pos = self.st.S[0], self.st.S[2], self.st.S[4]
        meshes = []
        w_rot, w_tr = self.st.W[16], self.st.W[17]
        verts, w_vfirst, tris = self.st.W[10], self.st.W[8], self.st.W[12]
        for k, wall in enumerate(self.scene.walls):
            if self.st.W[0][k] == 2:
                v = verts[w_vfirst[k]:w_vfirst[k + 1]]
                m = wall.to_mesh()
                meshes.append((wall.name, v.copy(), m.triangles))
            else:
                m = self._wall_meshes[k]
                meshes.append((wall.name, m.vertices_m @ w_rot[k].T + w_tr[k], m.triangles))
        self.vtk.write(self.vtk_index, self.step * self.dt, s_pos.copy(), s_rad, s_body, b_vel.copy(), meshes)
        self.vtk_index += 1
        self._vtk_last_step = self.step
        self.py_s["vtk"] += time.perf_counter() - t0

    def set_stage(self, stage) -> None:
        st = self.st
        mv_kind, mv_vel, mv_apt, mv_axis, mv_omega, mv_rate, mv_t, _ = st.MV
        w_rot, w_tr, w_r0, w_t0, moving = st.W[16], st.W[17], st.W[18], st.W[19], st.W[14]
        w_r0[:] = w_rot
        w_t0[:] = w_tr
        for k, wall in enumerate(self.scene.walls):
            m = stage.motions.get(wall.name)
            mv_kind[k] = 0
            mv_vel[k] = 0.0
            mv_omega[k] = 0.0
            mv_apt[k] = 0.0
            mv_axis[k] = (1.0, 0.0, 0.0)
            mv_rate[k] = 0.0
            mv_t[k] = (0.0, math.inf)
            if m is None or m.kind == "fixed":
                moving[k] = False
                continue
            moving[k] = True
            mv_t[k] = (m.start_s, m.stop_s)
            if m.kind == "translate":
                mv_kind[k] = 1
                mv_vel[k] = m.velocity_m_s
            else:
                a = np.asarray(m.axis_direction, float)
                a = a / detmath.norm3(a)
                mv_kind[k] = 2
                mv_axis[k] = a
                mv_apt[k] = m.axis_point_m
                mv_rate[k] = m.rate_rad_s
                mv_omega[k] = m.rate_rad_s * a
        # Planes and cylinders go through the neighbour lists, as meshes do, when they stand still
        # or translate by at most 1/400 of the skin per step (a tube lifted at 0.05 m/s moves
        # 1.3 um per step against a 1.65 mm skin): their displacement since the last build counts
        # towards the rebuild criterion, and lists rebuilt for the flow anyway are rarely rebuilt
        # for them.  Faster ones (a guide struck away at 2 m/s) and rotating ones are checked
        # against every sphere at every step.
        dt = float(st.P[2][FP_DT])
        skin = float(st.P[2][FP_SKIN])
        brute = st.W[23]
        for k in range(st.n_w):
            m = stage.motions.get(self.scene.walls[k].name)
            slow = (m is not None and m.kind == "translate"
                    and detmath.norm3(np.asarray(m.velocity_m_s, float)) * dt <= skin / 400.0)
            brute[k] = bool(moving[k]) and st.W[0][k] != 2 and not slow
        st.MV[7] = np.array([k for k in range(st.n_w) if brute[k]], np.int64)

    def end_stage_pose(self, tau: float) -> None:
        """Walls stand where the stage's motions left them (already so in w_rot/w_tr)."""
        st = self.st
        MV = st.MV
        W = st.W
        for k in range(st.n_w):
            if W[14][k]:
                wall_pose(k, tau, MV[0], MV[1], MV[2], MV[3], MV[5], MV[6], W[18], W[19], W[16], W[17], W[20])

    def diverged(self) -> None:
        err = self.st.P[3]
        code, step = int(err[0]), int(err[1])
        cause = _CAUSES.get(code, "nan")
        t = step * self.dt
        what = {"nan": "a position or velocity became NaN",
                "left_domain": f"body {int(err[2])} left the domain "
                               f"[{self.scene.domain_lo_m}, {self.scene.domain_hi_m}]",
                "overlap": f"an overlap exceeded {self.scene.max_overlap_fraction:g} of the smaller radius"}[cause]
        raise SimulationDiverged(
            f"The DEM run diverged at step {step} (t = {t:.6g} s): {what}. The time step is {self.dt:.3g} s "
            f"(rayleigh_fraction {self.scene.rayleigh_fraction:g}); try a smaller time step "
            f"(Scene.timestep_s or a smaller Scene.rayleigh_fraction).",
            cause=cause, step=step, time_s=t)

    # -- main loop -------------------------------------------------------------------
    def execute(self) -> RunResult:
        scene, st = self.scene, self.st
        rec = scene.record
        dt = self.dt
        total_steps = sum(max(1, int(math.ceil(s.duration_s / dt - 1e-9))) for s in scene.stages)
        if rec.vtk_dir:
            from ..geometry import wall_to_mesh
            from ..vtk import VtkSeriesWriter

            self.vtk = VtkSeriesWriter(rec.vtk_dir, scene)
            size = float(np.max(np.subtract(scene.domain_hi_m, scene.domain_lo_m)))
            self._wall_meshes = [None if isinstance(w, (MeshWall, RectangleWall)) else wall_to_mesh(w, size_m=size)
                                 for w in scene.walls]
        vtk_interval = rec.vtk_interval_s or rec.interval_s
        self.set_stage(scene.stages[0])
        st.NL = prime(st.B, st.S, tuple(st.W), tuple(st.MV), st.C, st.BUF, st.NL, st.P, st.n_chunks, st.TM)
        if st.P[3][0] != 0:
            st.P[3][1] = 0
            self.diverged()
        self.record_frame()
        self.write_vtk()
        n_frame = 1
        n_vtk = 1
        next_frame = (int(math.ceil(rec.interval_s / dt - 1e-9)) if rec.interval_s else None)
        next_vtk = (int(math.ceil(vtk_interval / dt - 1e-9)) if (self.vtk and vtk_interval) else None)
        stage_end_s = []
        at_rest = False
        bar = None
        show = self.progress
        if show is None:
            show = bool(getattr(sys.stderr, "isatty", lambda: False)())
        t_start = time.perf_counter()
        steps_per_call = 64
        guard = _ThreadGuard(st.threads) if (st.par and st.threads > 1) else None
        self.guard = guard
        fp = st.P[2]
        threads_now = st.threads
        for si, stage in enumerate(scene.stages):
            if si > 0:
                t0 = time.perf_counter()
                self.set_stage(stage)
                st.NL = rebuild(st.B, st.S, tuple(st.W), st.NL, st.P, st.n_chunks)
                self.py_s["stage_setup"] += time.perf_counter() - t0
            stage_step0 = self.step
            n_stage = max(1, int(math.ceil(stage.duration_s / dt - 1e-9)))
            stop = stage.stop
            check_every = max(1, int(round(stop.check_interval_s / dt))) if stop else None
            next_check = stage_step0 + check_every if stop else None
            ended_by_rest = False
            W, MV = tuple(st.W), tuple(st.MV)
            while self.step < stage_step0 + n_stage:
                target = stage_step0 + n_stage
                for ev in (next_frame, next_vtk, next_check):
                    if ev is not None and ev > self.step:
                        target = min(target, ev)
                target = min(target, self.step + steps_per_call)
                if guard is not None:
                    k = guard.threads(target - self.step)
                    if k != threads_now:   # how the chunks are shared out, never what they compute
                        numba.set_num_threads(k)
                        fp[FP_THREADS] = k
                        threads_now = k
                t0 = time.perf_counter()
                step, nreb, st.NL = advance(target - self.step, self.step, stage_step0, st.B, st.S, W, MV,
                                            st.C, st.BUF, st.NL, st.P, st.n_chunks, st.TM)
                el = time.perf_counter() - t0
                if guard is not None:
                    guard.observe(threads_now, el, step - self.step)
                self.advance_wall_s += el
                n_done = step - self.step
                self.step = step
                self.n_rebuilds += nreb
                if st.P[3][0] != 0:
                    if bar is not None:
                        bar.close()
                    self.diverged()
                # adapt the block size: ~0.25 s of work per call
                per_step = el / max(n_done, 1)
                steps_per_call = int(min(max(0.25 / max(per_step, 1e-9), 16), 1_000_000))
                if bar is None and show is not False and self.progress is not False:
                    expected = (time.perf_counter() - t_start) / max(self.step, 1) * total_steps
                    if self.progress is True or expected > self.backend.progress_min_seconds:
                        from tqdm import tqdm

                        bar = tqdm(total=total_steps, initial=self.step, unit="step", file=sys.stderr,
                                   desc=f"numba {st.n_s} spheres", leave=False)
                if bar is not None:
                    bar.update(n_done)
                if next_frame is not None and self.step >= next_frame:
                    self.record_frame()
                    n_frame += 1
                    next_frame = int(math.ceil(n_frame * rec.interval_s / dt - 1e-9))
                if next_vtk is not None and self.step >= next_vtk:
                    self.write_vtk()
                    n_vtk += 1
                    next_vtk = int(math.ceil(n_vtk * vtk_interval / dt - 1e-9))
                if next_check is not None and self.step >= next_check:
                    t0 = time.perf_counter()
                    ke = self.kinetic_energy()
                    self.py_s["at_rest_checks"] += time.perf_counter() - t0
                    if rec.kinetic_energy:
                        self.energy.append((self.step * dt, ke))
                    if (self.step - stage_step0) * dt >= stop.min_time_s - 1e-12 and ke < stop.kinetic_energy_j:
                        ended_by_rest = True
                        break
                    next_check += check_every
            self.end_stage_pose((self.step - stage_step0) * dt)
            stage_end_s.append(self.step * dt)
            if si == len(scene.stages) - 1:
                if stop is not None:
                    at_rest = ended_by_rest
                else:
                    at_rest = self.kinetic_energy() < 1e-9 * max(st.n_b, 1)
        if bar is not None:
            bar.close()
        if guard is not None and threads_now != st.threads:
            numba.set_num_threads(st.threads)
            fp[FP_THREADS] = st.threads
        self.record_frame()
        if self.vtk is not None:
            if self._vtk_last_step != self.step:
                self.write_vtk()
            self.vtk.close()
        return self.result(stage_end_s, at_rest)

    def result(self, stage_end_s, at_rest) -> RunResult:
        st, scene = self.st, self.scene
        fr = self.frames
        times = np.array([f[0] for f in fr])
        wall_forces = {}
        if scene.record.wall_forces:
            for k, w in enumerate(scene.walls):
                wall_forces[w.name] = np.array([f[5][k] for f in fr]).reshape(len(fr), 3)
        en = sorted(dict(self.energy).items())
        diag = RunDiagnostics(
            backend="numba", backend_version=self.backend.version(), steps=self.step,
            simulated_time_s=self.step * self.dt, wall_time_s=0.0, timestep_s=self.dt, at_rest=bool(at_rest),
            stage_end_s=stage_end_s, n_bodies=st.n_b, n_spheres=st.n_s,
            extra={"threads": st.threads, "parallel_kernels": st.par, "threading_layer": _threading_layer(),
                   "thread_guard": self.guard.summary() if self.guard is not None else None,
                   "neighbour_rebuilds": self.n_rebuilds,
                   "skin_m": float(st.P[2][FP_SKIN]), "rolling_arm": self.backend.rolling_arm,
                   "clamp_normal_force": self.backend.clamp_normal_force, "kernel_version": KERNEL_VERSION,
                   "contact_model": self.backend.contact_model, "phase_seconds": self.phase_seconds(),
                   "contact_model_choices": self.backend.preset.describe()})
        return RunResult(
            body_templates=[b.template for b in self.bodies], times_s=times,
            positions_m=np.array([f[1] for f in fr]).reshape(len(fr), st.n_b, 3),
            quaternions=np.array([f[2] for f in fr]).reshape(len(fr), st.n_b, 4),
            velocities_m_s=np.array([f[3] for f in fr]).reshape(len(fr), st.n_b, 3),
            angular_velocities_rad_s=np.array([f[4] for f in fr]).reshape(len(fr), st.n_b, 3),
            wall_forces_n=wall_forces,
            energy_times_s=np.array([e[0] for e in en]), kinetic_energy_j=np.array([e[1] for e in en]),
            diagnostics=diag)
