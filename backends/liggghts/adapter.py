"""The LIGGGHTS backend: finds the binary, writes a scene's input deck, runs it and reads
back what the scene asked to record.

Modelled on statsmodels' wrapper of the X-13 binary: the program is found by explicit
path, then the environment variable ``DOE_STRAW_LIGGGHTS``, then ``PATH``; a missing
program raises :class:`straw_errors.BackendNotFoundError` saying how to install it; a dry
run only writes the input files; the program's ``ERROR`` lines become
:class:`straw_errors.ExternalProgramError` carrying the line and the log path.
"""

from __future__ import annotations

import math
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np

from straw_errors import (BackendError, BackendNotFoundError, ConfigError, ExternalProgramError,
                          SimulationDiverged)

from ..result import RunDiagnostics, RunResult, quaternion_to_matrix
from ..scene import Scene
from . import reader
from .script import InputDeck, ScriptOptions, build_deck

__all__ = ["LiggghtsBackend", "ADAPTER_VERSION", "ENV_VAR", "INSTALL_HINT", "find_liggghts",
           "RestitutionCalibration", "RestitutionMapping", "calibrate_restitution_mapping", "flat_drop_restitution"]

ADAPTER_VERSION = "2"
"""Version of this adapter (deck writer and reader), part of :meth:`LiggghtsBackend.version`.

The backend's version string, ``"<LIGGGHTS version> (adapter <ADAPTER_VERSION>)"``, goes
into the identity of stored campaign runs, so a run made with another adapter is not taken
for the same run.  Rule: bump this (an integer, as a string) in the same change whenever
what the adapter writes into the input deck or how it reads the output back can change a
result (the trajectories, wall forces, kinetic energy or stage ends of any scene); leave it
for changes that cannot (messages, diagnostics, refactoring, documentation).

History: unversioned (version string the bare LIGGGHTS version) -- the first adapter;
``"2"`` -- fixed axis-aligned planes of scenes that record wall forces are meshes (their
force is read back), and the force of a plane primitive is NaN instead of zero.
"""

ENV_VAR = "DOE_STRAW_LIGGGHTS"
INSTALL_HINT = ("Install LIGGGHTS (on Debian and Ubuntu: `sudo apt-get install liggghts`, which provides "
                "/usr/bin/liggghts), or point the environment variable DOE_STRAW_LIGGGHTS at the binary, or pass "
                "LiggghtsBackend(executable='/path/to/liggghts').")


def find_liggghts(executable: str | os.PathLike | None = None) -> str:
    """Path of the LIGGGHTS binary: ``executable``, then ``$DOE_STRAW_LIGGGHTS``, then ``PATH``.

    Raises
    ------
    BackendNotFoundError
        With the places searched and how to install LIGGGHTS.
    """
    def usable(p: str) -> str | None:
        if os.sep in p or (os.altsep and os.altsep in p):
            return p if os.path.isfile(p) and os.access(p, os.X_OK) else None
        return shutil.which(p)

    if executable is not None:
        p = usable(os.fspath(executable))
        if p is None:
            raise BackendNotFoundError(f"The LIGGGHTS binary given as executable={os.fspath(executable)!r} does not "
                                       f"exist or is not executable. {INSTALL_HINT}")
        return p
    env = os.environ.get(ENV_VAR)
    if env:
        p = usable(env)
        if p is None:
            raise BackendNotFoundError(f"The environment variable {ENV_VAR}={env!r} does not name an executable "
                                       f"LIGGGHTS binary. {INSTALL_HINT}")
        return p
    p = shutil.which("liggghts")
    if p is None:
        raise BackendNotFoundError(f"The LIGGGHTS binary 'liggghts' is not on PATH and {ENV_VAR} is not set. "
                                   f"{INSTALL_HINT}")
    return p


_VERSION_CACHE: dict[str, str] = {}


class LiggghtsBackend:
    """Run scenes on LIGGGHTS 3.8 (the open-source DEM code, Debian package ``liggghts``).

    Parameters
    ----------
    executable : str or path-like, optional
        The ``liggghts`` binary; default ``$DOE_STRAW_LIGGGHTS``, then ``liggghts`` on PATH.
    mpi_ranks : int
        MPI processes (``mpirun -np N``) for scenes of single spheres.  Multi-sphere scenes
        run serial whatever this says (a warning says so): the public version's
        ``fix multisphere`` is not relied on across processors (bodies spanning
        sub-domains, and the order of the gathered ``compute rigid`` rows that the
        read-back uses, are unchecked).
    workdir : str or path-like, optional
        Where run directories are made (``run-XXXX`` inside it); default the system
        temporary directory.
    keep_files : bool
        Keep the run directory after a successful run (it is always kept after a failure,
        so that the log named in the error exists).
    rolling_model : {"cdt", "epsd2", "none"}
        LIGGGHTS rolling-friction model for the scene's ``rolling_friction`` coefficients
        (LIGGGHTS has no EDEM constant directional torque; see ``docs/liggghts.md``).
    restitution_mapping : callable or dict, optional
        Applied to every restitution written: ``f(e, (mat_a, mat_b)) -> e_input`` or
        ``f(e)``, or a dict ``{(mat_a, mat_b): f}``.  Use it to run, on LIGGGHTS, the
        physical rebound a calibrated ``e`` means (see :func:`calibrate_restitution_mapping`).
    dry_run : bool
        ``run()`` only writes the input deck (no binary needed) and returns a result with
        the initial frame only, ``diagnostics.extra["dry_run"] = True`` and the paths in
        ``diagnostics.extra["input_script"]`` / ``["run_dir"]``.  The files are kept.
    extra_commands : list of str or dict, optional
        Raw LIGGGHTS commands (see :class:`backends.liggghts.script.ScriptOptions`); a
        list goes after the bodies, before the first stage.
    plane_primitives : {"auto", True, False}
        How a fixed, axis-aligned :class:`~backends.scene.PlaneWall` is written.
        ``"auto"`` (default): as a mesh (the plane cut to the domain box, so that LIGGGHTS
        reports its force) when the scene records wall forces (``Record.wall_forces``),
        else as a ``wall/gran`` primitive (exact, infinite).  ``True``: always a primitive;
        its force is not available (NaN, ``wall_forces_available`` false).  ``False``:
        always a mesh.  Planes that move or are not axis-aligned are always meshes.
    template_ntry : int
        LIGGGHTS' Monte-Carlo ``ntry`` per multi-sphere template.
    timeout_s : float, optional
        Kill LIGGGHTS after this wall time.

    Notes
    -----
    ``run`` returns a :class:`~backends.result.RunResult`.  Extra diagnostics: the run
    directory and log path, the LIGGGHTS command, the translation notes, the values
    written per material pair (after the restitution mapping), the insertion pose check
    (multi-sphere scenes) and the wall-force availability per wall
    (``diagnostics.extra["wall_forces_available"]``; an unavailable force is NaN).
    """

    name = "liggghts"

    def __init__(self, executable=None, mpi_ranks: int = 1, workdir=None, keep_files: bool = False,
                 rolling_model: str = "cdt", restitution_mapping=None, dry_run: bool = False,
                 extra_commands=None, plane_primitives: bool | str = "auto", template_ntry: int = 1_000_000,
                 timeout_s: float | None = None):
        if isinstance(mpi_ranks, bool) or not isinstance(mpi_ranks, (int, np.integer)) or mpi_ranks < 1:
            raise ConfigError(f"The 'mpi_ranks' parameter of LiggghtsBackend must be an int >= 1. Got {mpi_ranks!r} instead.")
        if timeout_s is not None and not (timeout_s > 0):
            raise ConfigError(f"The 'timeout_s' parameter of LiggghtsBackend must be a positive number, s. Got {timeout_s!r} instead.")
        self.executable = executable
        self.mpi_ranks = int(mpi_ranks)
        self.workdir = workdir
        self.keep_files = bool(keep_files)
        self.rolling_model = rolling_model
        self.restitution_mapping = restitution_mapping
        self.dry_run = bool(dry_run)
        self.extra_commands = extra_commands
        self.plane_primitives = bool(plane_primitives) if isinstance(plane_primitives, (bool, np.bool_)) \
            else plane_primitives
        self.template_ntry = template_ntry
        self.timeout_s = timeout_s
        self._script_options().validate()

    # -- protocol ------------------------------------------------------------------------
    def version(self) -> str:
        """The LIGGGHTS version from the binary's banner and the adapter version.

        Returns
        -------
        str
            ``"LIGGGHTS-PUBLIC 3.8.0 (adapter 2)"``: the banner's version, then
            :data:`ADAPTER_VERSION`.

        Raises
        ------
        BackendNotFoundError
            When the binary is missing or cannot be run.
        """
        return f"{self.liggghts_version()} (adapter {ADAPTER_VERSION})"

    def liggghts_version(self) -> str:
        """The binary's version alone, ``"LIGGGHTS-PUBLIC 3.8.0"`` (raises if it is missing)."""
        exe = find_liggghts(self.executable)
        if exe not in _VERSION_CACHE:
            try:
                out = subprocess.run([exe, "-h"], stdin=subprocess.DEVNULL, capture_output=True, timeout=60)
            except (OSError, subprocess.TimeoutExpired) as exc:
                raise BackendNotFoundError(f"Could not run {exe!r} to read its version: {exc}. {INSTALL_HINT}") from None
            text = (out.stdout + out.stderr).decode("utf-8", errors="replace")
            m = re.search(r"Version\s+([^,)]+)", text)
            _VERSION_CACHE[exe] = m.group(1).strip() if m else "LIGGGHTS (unknown version)"
        return _VERSION_CACHE[exe]

    def available(self) -> bool:
        try:
            find_liggghts(self.executable)
        except BackendNotFoundError:
            return False
        return True

    # -- inputs ------------------------------------------------------------------------
    def _script_options(self) -> ScriptOptions:
        return ScriptOptions(rolling_model=self.rolling_model, restitution_mapping=self.restitution_mapping,
                             extra_commands=self.extra_commands, plane_primitives=self.plane_primitives,
                             template_ntry=self.template_ntry)

    def build(self, scene: Scene) -> InputDeck:
        """The input deck of a scene (nothing written)."""
        return build_deck(scene, self._script_options())

    def write_inputs(self, scene: Scene, directory) -> Path:
        """Write the input script, STL meshes, template and data files into ``directory``.

        Returns
        -------
        Path
            The input script (``directory/in.liggghts``); run it there with
            ``liggghts -in in.liggghts``.
        """
        return self.build(scene).write(directory)

    # -- running -----------------------------------------------------------------------
    def run(self, scene: Scene, *, progress: bool | None = None) -> RunResult:
        """Run a scene (see the class docstring); a dry run only writes the inputs."""
        t0 = time.perf_counter()
        deck = self.build(scene)
        if self.dry_run:
            run_dir = self._new_run_dir()
            script = deck.write(run_dir)
            return self._dry_result(scene, deck, run_dir, script, time.perf_counter() - t0)
        exe = find_liggghts(self.executable)
        run_dir = self._new_run_dir()
        script = deck.write(run_dir)
        cmd = [exe, "-in", script.name, "-log", "log.liggghts", "-nocite"]
        extra: dict = {"run_dir": str(run_dir), "input_script": str(script), "log_path": str(run_dir / "log.liggghts"),
                       "notes": list(deck.notes)}
        ranks = self.mpi_ranks
        if ranks > 1 and deck.multisphere:
            msg = ("LiggghtsBackend: multi-sphere scenes run serial in LIGGGHTS-PUBLIC (fix multisphere); "
                   f"mpi_ranks={ranks} is ignored for this scene.")
            warnings.warn(msg, RuntimeWarning, stacklevel=2)
            extra["notes"].append(msg)
            ranks = 1
        env = dict(os.environ)
        if ranks > 1:
            mpirun = shutil.which("mpirun")
            if mpirun is None:
                raise BackendNotFoundError("mpi_ranks > 1 needs `mpirun` on PATH (Debian/Ubuntu: "
                                           "`sudo apt-get install openmpi-bin`), or use mpi_ranks=1.")
            cmd = [mpirun, "-np", str(ranks)] + cmd
            if hasattr(os, "geteuid") and os.geteuid() == 0:
                env.setdefault("OMPI_ALLOW_RUN_AS_ROOT", "1")
                env.setdefault("OMPI_ALLOW_RUN_AS_ROOT_CONFIRM", "1")
        extra["command"] = " ".join(cmd)
        screen, returncode = self._execute(cmd, run_dir, env, deck, progress)
        log_path = run_dir / "log.liggghts"
        log_text = reader.read_text(log_path) if log_path.exists() else screen
        self._check_errors(log_text + "\n" + screen, log_path, deck, returncode)
        result = self._read(scene, deck, run_dir, log_text, extra, time.perf_counter() - t0)
        if not self.keep_files:
            shutil.rmtree(run_dir, ignore_errors=True)
            for k in ("run_dir", "input_script", "log_path"):
                result.diagnostics.extra[k + "_deleted"] = result.diagnostics.extra.pop(k)
        return result

    def _new_run_dir(self) -> Path:
        base = self.workdir
        if base is not None:
            Path(base).mkdir(parents=True, exist_ok=True)
        return Path(tempfile.mkdtemp(prefix="liggghts-run-", dir=None if base is None else os.fspath(base)))

    def _execute(self, cmd, run_dir: Path, env, deck: InputDeck, progress) -> tuple[str, int]:
        show = progress if progress is not None else (sys.stderr.isatty() and deck.max_steps > 50_000)
        bar = None
        if show:
            try:
                from tqdm import tqdm

                bar = tqdm(total=deck.max_steps, unit="step", desc="liggghts", leave=False)
            except ImportError:  # pragma: no cover
                bar = None
        lines: list[str] = []
        t_start = time.monotonic()
        try:
            proc = subprocess.Popen(cmd, cwd=run_dir, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                    stderr=subprocess.STDOUT, env=env)
        except OSError as exc:
            raise BackendNotFoundError(f"Could not start {cmd[0]!r}: {exc}. {INSTALL_HINT}") from None
        try:
            assert proc.stdout is not None
            last = 0
            for raw in proc.stdout:
                line = raw.decode("utf-8", errors="replace")
                lines.append(line)
                if bar is not None:
                    parts = line.split()
                    if parts and parts[0].isdigit() and len(parts) == len(deck.thermo_columns):
                        step = int(parts[0])
                        if step > last:
                            bar.update(step - last)
                            last = step
                if self.timeout_s is not None and time.monotonic() - t_start > self.timeout_s:
                    proc.kill()
                    raise ExternalProgramError(f"LIGGGHTS ran longer than timeout_s={self.timeout_s} s and was "
                                               f"stopped; the log is {run_dir / 'log.liggghts'}.",
                                               line="", log_path=str(run_dir / "log.liggghts"))
            proc.wait()
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
            if proc.stdout is not None:
                proc.stdout.close()
            if bar is not None:
                bar.close()
        screen = "".join(lines)
        (run_dir / "screen.txt").write_text(screen)
        return screen, int(proc.returncode)

    @staticmethod
    def _lost_atoms(err: str, text: str, log_path: Path, deck: InputDeck) -> SimulationDiverged:
        """The error for LIGGGHTS' "Lost atoms": spheres crossed the (fixed) domain box.

        LIGGGHTS checks the count at thermo lines, so the loss happened after the last one
        printed.  LIGGGHTS 3.8 as packaged prints the remaining count twice ("original N current
        N"); the count before comes from the last thermo line's ``atoms`` column.  Spheres of many
        bodies lost at once are the mark of a numerical blow-up (contact forces growing from step
        to step until spheres are shot out of any box), not of one body leaving a small domain.
        """
        thermo = reader.parse_thermo(text, len(deck.thermo_columns))
        step = int(thermo.steps[-1]) if len(thermo.steps) else -1
        t = step * deck.timestep_s
        before = None
        if len(thermo.steps) and "atoms" in deck.thermo_columns:
            before = int(thermo.values[-1, deck.thermo_columns.index("atoms")])
        nums = re.findall(r"\d+", err.split("current", 1)[-1])
        left = int(nums[0]) if nums else None
        where = f"after step {step} (t = {t:.6g} s, the last thermo line) and by step {step + deck.thermo_every}"
        smaller = (f"For a blow-up, try a smaller time step (the test option rayleigh_fraction or "
                   f"Scene.rayleigh_fraction; this run's step was {deck.timestep_s:.4g} s): long multi-sphere straws "
                   f"lying along a steel wall have blown up in LIGGGHTS 3.8 at 20 % of the Rayleigh time "
                   f"(docs/agreement.md, the 30 mm side plate)")
        what = f"spheres left the domain box {where}"
        hint = (f"either a body flew out of the box (enlarge the scene's domain) or the run blew up numerically, "
                f"contact forces growing from step to step until spheres are shot out. {smaller}")
        if before is not None and left is not None and before > left:
            per_body = before / max(1, len(deck.bodies))
            lost = before - left
            what = f"{lost} of {before} spheres left the domain box {where}"
            if lost > per_body:
                hint = (f"more than one body's spheres (about {per_body:.0f} each) at once, the mark of a numerical "
                        f"blow-up, in which contact forces grow from step to step until spheres are shot out. "
                        f"{smaller}")
        return SimulationDiverged(f"LIGGGHTS: {what}; {hint}. LIGGGHTS said {err!r}; log: {log_path}",
                                  cause="left_domain", step=step, time_s=t)

    def _check_errors(self, text: str, log_path: Path, deck: InputDeck, returncode: int) -> None:
        err = reader.find_error_line(text)
        if err is not None:
            if "Lost atoms" in err:
                raise self._lost_atoms(err, text, log_path, deck)
            raise ExternalProgramError(f"LIGGGHTS stopped with: {err}  (log: {log_path})", line=err,
                                       log_path=str(log_path))
        rc = returncode
        if rc != 0:
            tail = "\n".join(text.strip().split("\n")[-5:])
            raise ExternalProgramError(f"LIGGGHTS exited with status {rc} (log: {log_path}); last lines:\n{tail}",
                                       line=tail.split("\n")[-1] if tail else "", log_path=str(log_path))
        thermo = reader.parse_thermo(text, len(deck.thermo_columns))
        if len(thermo.values) and not np.all(np.isfinite(thermo.values)):
            bad = int(thermo.steps[np.nonzero(~np.all(np.isfinite(thermo.values), axis=1))[0][0]])
            raise SimulationDiverged(f"LIGGGHTS reported a non-finite value (NaN) at step {bad}; try a smaller time "
                                     f"step. Log: {log_path}", cause="nan", step=bad, time_s=bad * deck.timestep_s)

    # -- results -----------------------------------------------------------------------
    def _dry_result(self, scene, deck: InputDeck, run_dir: Path, script: Path, wall_s: float) -> RunResult:
        b = deck.bodies
        nb = len(b)
        pos = np.array([x.position_m for x in b], float).reshape(1, nb, 3)
        quat = np.array([x.quaternion for x in b], float).reshape(1, nb, 4)
        vel = np.array([x.velocity_m_s for x in b], float).reshape(1, nb, 3)
        om = np.array([x.angular_velocity_rad_s for x in b], float).reshape(1, nb, 3)
        diag = RunDiagnostics(backend=self.name, backend_version="dry run (not run)", steps=0, simulated_time_s=0.0,
                              wall_time_s=wall_s, timestep_s=deck.timestep_s, at_rest=False, stage_end_s=[],
                              n_bodies=nb, n_spheres=int(sum(scene.templates[x.template].n_spheres for x in b)),
                              extra={"dry_run": True, "run_dir": str(run_dir), "input_script": str(script),
                                     "files": sorted(deck.files), "notes": list(deck.notes),
                                     "contact_table": _pairs_jsonable(deck.contact_table)})
        mass = np.array([scene.templates[x.template].mass_kg for x in b])
        ke = np.array([0.5 * float(np.sum(mass * np.sum(vel[0] ** 2, axis=1)))])
        return RunResult([x.template for x in b], np.zeros(1), pos, quat, vel, om,
                         {w.name: np.zeros((1, 3)) for w in scene.walls}, np.zeros(1), ke, diag)

    def _read(self, scene: Scene, deck: InputDeck, run_dir: Path, log_text: str, extra: dict,
              wall_s: float) -> RunResult:
        out = run_dir / "output"
        dt = deck.timestep_s
        bodies = deck.bodies
        nb = len(bodies)
        templates = scene.templates
        thermo = _main_thermo(log_text, deck)
        markers = reader.parse_markers(log_text)
        a0 = reader.read_dump(out / "atoms_initial.dump")[0]
        af = reader.read_dump(out / "atoms_final.dump")[0]
        final_step = af.step
        if deck.multisphere:
            frames = reader.read_dump(out / "bodies.dump")
            b0 = reader.read_dump(out / "bodies_initial.dump")[0]
            bf = reader.read_dump(out / "bodies_final.dump")[0]
            if not frames or frames[-1].step != bf.step:
                frames.append(bf)
            for fr in frames:
                if len(fr.data) != nb:
                    raise SimulationDiverged(f"LIGGGHTS holds {len(fr.data)} of {nb} bodies at step {fr.step} (bodies "
                                             "were lost); log: " + str(run_dir / "log.liggghts"),
                                             cause="left_domain", step=fr.step, time_s=fr.step * dt)
            data = np.stack([fr.data for fr in frames])          # (F, nb, 13)
            steps = np.array([fr.step for fr in frames])
            check = reader.pose_check(templates, bodies, a0, b0)
            check.update(self._order_check(templates, bodies, af, bf))
            extra["pose_check"] = check
            q_req = np.array([b.quaternion for b in bodies], float)
            q_req /= np.linalg.norm(q_req, axis=1, keepdims=True)
            q0 = data[0, :, 3:7] / np.linalg.norm(data[0, :, 3:7], axis=1, keepdims=True)
            q_off = reader.quat_multiply(reader.quat_conjugate(q0), q_req)     # LIGGGHTS body frame -> ours
            pos = data[:, :, 0:3]
            quat = reader.quat_multiply(data[:, :, 3:7], q_off[None])
            quat /= np.linalg.norm(quat, axis=2, keepdims=True)
            vel = data[:, :, 7:10]
            om = data[:, :, 10:13]
        else:
            frames = reader.read_dump(out / "atoms.dump")
            if not frames or frames[-1].step != af.step:
                frames.append(af)
            for fr in frames:
                if len(fr.data) != nb:
                    raise SimulationDiverged(f"LIGGGHTS holds {len(fr.data)} of {nb} spheres at step {fr.step}; log: "
                                             + str(run_dir / "log.liggghts"), cause="left_domain", step=fr.step,
                                             time_s=fr.step * dt)
            steps = np.array([fr.step for fr in frames])
            pos = np.stack([np.column_stack([fr.col("x"), fr.col("y"), fr.col("z")]) for fr in frames])
            vel = np.stack([np.column_stack([fr.col("vx"), fr.col("vy"), fr.col("vz")]) for fr in frames])
            om = np.stack([np.column_stack([fr.col("omegax"), fr.col("omegay"), fr.col("omegaz")]) for fr in frames])
            quat = np.broadcast_to(np.array([b.quaternion for b in bodies], float), (len(frames), nb, 4)).copy()
            extra["pose_check"] = reader.pose_check(templates, bodies, a0, None)
            extra["notes"].append("single-sphere bodies: LIGGGHTS' atom_style granular keeps no orientation; "
                                  "quaternions are the initial ones.")
        times = steps * dt
        # wall forces at the frames
        wall_forces = {}
        missing = []
        for w in scene.walls:
            cols = deck.wall_force_columns.get(w.name)
            if cols is None or not len(thermo.steps):
                # not measured (a plane primitive): NaN, so that it cannot pass for a zero force
                wall_forces[w.name] = np.full((len(steps), 3), np.nan)
                missing.append(w.name)
                continue
            idx = [deck.thermo_columns.index(c) for c in cols]
            wall_forces[w.name] = thermo.at_steps(steps)[:, idx]
        extra["wall_forces_available"] = {w.name: w.name not in missing for w in scene.walls}
        if missing:
            extra["notes"].append(f"no LIGGGHTS wall force for {missing} (plane primitives): NaN returned.")
        # kinetic energy
        if len(thermo.steps):
            e_t = thermo.steps * dt
            cols = deck.thermo_columns
            ke = thermo.values[:, cols.index("c_ke_t")] + thermo.values[:, cols.index("c_ke_r")]
        else:
            e_t, ke = np.zeros(0), np.zeros(0)
        # stages
        stage_end, rest_flags = [], []
        for m in markers:
            parts = m.split()
            if len(parts) >= 6 and parts[0] == "stage" and parts[2] == "end":
                stage_end.append(int(parts[4]) * dt)
                rest_flags.append(parts[6] == "1" if len(parts) > 6 else False)
        last_stage = scene.stages[-1]
        if last_stage.stop is not None:
            at_rest = bool(rest_flags[-1]) if rest_flags else False
        else:
            at_rest = bool(len(ke) and ke[-1] < 1e-9 * max(nb, 1))
        extra["contact_table"] = _pairs_jsonable(deck.contact_table)
        extra["wall_kinds"] = dict(deck.wall_kinds)
        extra["frame_every_steps"] = deck.frame_every
        extra["thermo_every_steps"] = deck.thermo_every
        extra["rolling_model"] = self.rolling_model
        extra["phase_seconds"] = log_phase_seconds(log_text)
        extra["multisphere"] = deck.multisphere
        extra["liggghts_version"] = self.liggghts_version()
        extra["adapter_version"] = ADAPTER_VERSION
        diag = RunDiagnostics(
            backend=self.name, backend_version=self.version(), steps=int(final_step),
            simulated_time_s=float(final_step * dt), wall_time_s=wall_s, timestep_s=dt, at_rest=at_rest,
            stage_end_s=stage_end, n_bodies=nb, n_spheres=int(sum(templates[b.template].n_spheres for b in bodies)),
            extra=extra,
        )
        result = RunResult([b.template for b in bodies], times, pos, quat, vel, om, wall_forces, e_t, ke, diag)
        if scene.record.vtk_dir:
            _write_vtk(scene, result)
        return result

    @staticmethod
    def _order_check(templates, bodies, atoms: reader.DumpFrame, body_frame: reader.DumpFrame) -> dict:
        """Check, at the final state, that ``compute rigid`` row i is body i (its centre of mass
        agrees with the rigid fit of the spheres tagged i+1) and how far the two read-backs differ."""
        x = np.column_stack([atoms.col("x"), atoms.col("y"), atoms.col("z")])
        v = np.column_stack([atoms.col("vx"), atoms.col("vy"), atoms.col("vz")])
        w = np.column_stack([atoms.col("omegax"), atoms.col("omegay"), atoms.col("omegaz")])
        owner = atoms.col("id_multisphere").astype(int) - 1
        d_pos, d_vel = 0.0, 0.0
        for i, b in enumerate(bodies):
            t = templates[b.template]
            sel = owner == i
            row = body_frame.data[i]
            q = row[3:7]
            fit = reader.reconstruct_body(t.centres_m, x[sel], v[sel], w[sel], quaternion_to_matrix(q))
            dp = float(np.linalg.norm(fit["position_m"] - row[:3]))
            if dp > 0.5 * t.bounding_radius_m:
                raise BackendError(f"LIGGGHTS body rows are not in insertion order (body {i}: compute rigid centre "
                                   f"{row[:3]} m, spheres fitted at {fit['position_m']} m).")
            d_pos = max(d_pos, dp)
            d_vel = max(d_vel, float(np.linalg.norm(fit["velocity_m_s"] - row[7:10])))
        return {"final_fit_vs_rigid_position_m": d_pos, "final_fit_vs_rigid_velocity_m_s": d_vel}


_TIMING = re.compile(r"^(Pair|Neigh|Comm|Outpt|Modify|Other)\s+time \(%\) = ([-+0-9.eE]+)", re.M)
_LOOP = re.compile(r"^Loop time of ([-+0-9.eE]+) on", re.M)
_TIMING_NAMES = {"Pair": "pair", "Neigh": "neighbour", "Comm": "communication", "Outpt": "output",
                 "Modify": "fixes", "Other": "other"}


def log_phase_seconds(log_text: str) -> dict:
    """LIGGGHTS' own time breakdown, summed over the ``run`` commands of a log: ``pair`` (pair
    style: sphere-sphere contacts), ``neighbour`` (neighbour lists), ``communication``,
    ``output`` (dumps, thermo) and ``other`` (in LIGGGHTS 3.8 everything else: the fixes, that
    is walls and meshes, fix multisphere's body update, integration), with ``loop`` the total
    of the ``Loop time`` lines.  Empty when the log has none."""
    out: dict[str, float] = {}
    for name, value in _TIMING.findall(log_text):
        key = _TIMING_NAMES[name]
        out[key] = out.get(key, 0.0) + float(value)
    loops = [float(x) for x in _LOOP.findall(log_text)]
    if loops:
        out["loop"] = sum(loops)
    return {k: round(v, 6) for k, v in out.items()}


def _main_thermo(log_text: str, deck: InputDeck) -> reader.ThermoTable:
    """Thermo lines of the stages; for multi-sphere runs the line at step 0 is the last line
    of the insertion step (the same state, mesh forces counted once)."""
    n = len(deck.thermo_columns)
    marker = "DOE_STRAW frames start"
    cut = log_text.find(marker)
    if cut < 0:
        return reader.parse_thermo(log_text, n)
    main = reader.parse_thermo(log_text[cut:], n)
    if deck.multisphere:
        pre = reader.parse_thermo(log_text[:cut], n)
        if len(pre.steps):
            row = pre.values[-1].copy()
            row[0] = 0.0
            keep = main.steps != 0
            main = reader.ThermoTable(main.columns, np.concatenate([[0], main.steps[keep]]),
                                      np.vstack([row[None], main.values[keep]]))
    return main


def _pairs_jsonable(table: dict) -> dict:
    return {f"{a}-{b}": dict(v) for (a, b), v in table.items()}


def _write_vtk(scene: Scene, result: RunResult) -> None:
    """ParaView files of the recorded frames (walls drawn where they start)."""
    from ..vtk import VtkSeriesWriter

    every = scene.record.vtk_interval_s or 0.0
    t = result.times_s
    chosen, last = [], -math.inf
    for f in range(len(t)):
        if f == len(t) - 1 or t[f] >= last + every - 1e-12:
            chosen.append(f)
            last = t[f]
    with VtkSeriesWriter(scene.record.vtk_dir, scene) as w:
        for k, f in enumerate(chosen):
            c, r, owner = result.sphere_positions_m(scene.templates, frame=f)
            w.write(k, float(t[f]), c, r, owner, result.velocities_m_s[f])


# --------------------------------------------------------------------------------------
# restitution mapping
# --------------------------------------------------------------------------------------


def flat_drop_restitution(backend: "LiggghtsBackend", template, particle_material, wall_material,
                          e_input: float, release_height_m: float = 0.07, timestep_s: float | None = None,
                          record_interval_s: float = 2e-4) -> float:
    """Effective restitution of ``template`` dropped flat (body x axis horizontal) on a plate.

    Runs one frictionless LIGGGHTS drop with input restitution ``e_input`` for the
    particle-wall pair and returns ``sqrt(h / H)``, ``h`` the first rebound apex of the
    centre of mass, ``H`` the fall height (both above the resting height).
    """
    from ..scene import Body, ContactParams, PlaneWall, Record, Stage, pair_key

    # lowest point of the body lying flat: its spheres' lowest z (body z up)
    rest = float(np.max(template.radii_m - template.centres_m[:, 2]))
    g = 9.81
    v_imp = math.sqrt(2 * g * release_height_m)
    duration = v_imp / g * 2.2 + 0.01
    pm, wm = particle_material, wall_material
    contacts = {pair_key(pm.name, wm.name): ContactParams(e_input, 0.0, 0.0),
                pair_key(pm.name, pm.name): ContactParams(0.5, 0.0, 0.0)}
    scene = Scene(materials={pm.name: pm, wm.name: wm}, contacts=contacts, templates={template.name: template},
                  walls=[PlaneWall("plate", wm.name, (0.0, 0.0, 0.0), (0.0, 0.0, 1.0))],
                  bodies=[Body(template.name, (0.0, 0.0, rest + release_height_m))],
                  stages=[Stage("drop", duration)], timestep_s=timestep_s,
                  domain_lo_m=(-0.2, -0.2, -0.02), domain_hi_m=(0.2, 0.2, release_height_m + 0.2),
                  record=Record(interval_s=record_interval_s, wall_forces=False), meta={"test": "flat-drop"})
    res = backend.run(scene)
    h = res.positions_m[:, 0, 2] - rest
    v = res.velocities_m_s[:, 0, 2]
    i = np.nonzero(v < 0)[0]
    if len(i) == 0:
        return math.nan
    j = i[0] + np.nonzero(v[i[0]:] > 0)[0]
    if len(j) == 0:
        return 0.0
    k = j[0] + np.nonzero(v[j[0]:] <= 0)[0]
    if len(k) == 0:
        return math.nan
    k = k[0]
    hp = float(h[max(k - 1, 0):k + 2].max())
    if 0 < k < len(h) - 1:
        c = np.polyfit(res.times_s[k - 1:k + 2] - res.times_s[k], h[k - 1:k + 2], 2)
        if c[0] < 0:
            hp = float(np.polyval(c, -c[1] / (2 * c[0])))
    return math.sqrt(max(hp, 0.0) / release_height_m)


@dataclass
class RestitutionCalibration:
    """Result of :func:`calibrate_restitution_mapping`.

    Attributes
    ----------
    template : str
    e_target : float
        Restitution the body should show (the calibrated, physical value).
    e_input : float
        Restitution to give LIGGGHTS for that (NaN when none in (0.05, 1] reaches it).
    e_achieved : float
        Effective restitution of the flat drop with ``e_input``.
    evaluations : list of (e_input, e_effective)
        Every LIGGGHTS drop run, in order.
    converged : bool
    message : str
    """

    template: str
    e_target: float
    e_input: float
    e_achieved: float
    evaluations: list = field(default_factory=list)
    converged: bool = False
    message: str = ""

    def summary(self) -> str:
        lines = [f"restitution mapping for template {self.template!r} dropped flat:",
                 f"  target e = {self.e_target:.4g}  ->  LIGGGHTS input e = {self.e_input:.4g} "
                 f"(achieved {self.e_achieved:.4g}, {'converged' if self.converged else 'NOT converged'})",
                 "  runs (e_input, e_effective): " + ", ".join(f"({a:.4g}, {b:.4g})" for a, b in self.evaluations)]
        if self.message:
            lines.append("  " + self.message)
        return "\n".join(lines)


class RestitutionMapping:
    """A restitution mapping for ``LiggghtsBackend(restitution_mapping=...)`` built from
    calibrations: ``e_input = interp(e, e_targets, e_inputs)`` for the given pairs.

    Parameters
    ----------
    calibrations : sequence of RestitutionCalibration
        Converged calibrations of one template at several targets (sorted internally).
    pairs : sequence of (mat_a, mat_b), optional
        Pairs it applies to; default all.  Outside the calibrated range of ``e`` it raises
        :class:`straw_errors.ConfigError` rather than extrapolate.
    """

    def __init__(self, calibrations: Sequence[RestitutionCalibration], pairs=None):
        ok = sorted((c for c in calibrations if c.converged), key=lambda c: c.e_target)
        if not ok:
            raise ConfigError("RestitutionMapping needs at least one converged RestitutionCalibration.")
        self.e_targets = np.array([c.e_target for c in ok])
        self.e_inputs = np.array([c.e_input for c in ok])
        from ..scene import pair_key

        self.pairs = None if pairs is None else {pair_key(*p) for p in pairs}

    def __call__(self, e: float, pair: tuple) -> float:
        if self.pairs is not None and tuple(pair) not in self.pairs:
            return float(e)
        lo, hi = self.e_targets[0], self.e_targets[-1]
        if len(self.e_targets) == 1:
            if abs(e - lo) > 1e-9:
                raise ConfigError(f"RestitutionMapping was calibrated at e = {lo:.4g} only; got e = {e:.4g}.")
            return float(self.e_inputs[0])
        if not (lo - 1e-9 <= e <= hi + 1e-9):
            raise ConfigError(f"RestitutionMapping is calibrated for e in [{lo:.4g}, {hi:.4g}]; got e = {e:.4g}.")
        return float(np.interp(e, self.e_targets, self.e_inputs))


def calibrate_restitution_mapping(template, e_target: float, particle_material, wall_material, *,
                                  backend: LiggghtsBackend | None = None, release_height_m: float = 0.07,
                                  timestep_s: float | None = None, xtol: float = 2e-3,
                                  max_runs: int = 16) -> RestitutionCalibration:
    """The LIGGGHTS input restitution that makes ``template`` dropped flat rebound with ``e_target``.

    LIGGGHTS damps each sphere contact of a multi-sphere body with the whole body's mass,
    so a straw landing flat (all spheres at once) rebounds far below its input
    restitution.  This finds, by LIGGGHTS drop runs (:func:`flat_drop_restitution`) and
    Brent's method (:func:`scipy.optimize.brentq`) on ``[e_target, 1]``, the input that
    restores the target rebound.

    Parameters
    ----------
    template : ParticleTemplate
        Dropped with its body x axis horizontal and body z up.
    e_target : float
        Wanted effective restitution, in (0.05, 1].
    particle_material, wall_material : Material
    backend : LiggghtsBackend, optional
        Default ``LiggghtsBackend()`` (its restitution_mapping is ignored).
    release_height_m : float
        Fall height of the lowest point, m.
    timestep_s : float, optional
        Default 20 % of the Rayleigh time.
    xtol : float
        Tolerance on the input restitution.
    max_runs : int

    Returns
    -------
    RestitutionCalibration
    """
    from scipy.optimize import brentq

    if not (0.05 < e_target <= 1.0):
        raise ConfigError(f"The 'e_target' parameter of calibrate_restitution_mapping must be in (0.05, 1]. "
                          f"Got {e_target!r} instead.")
    base = backend or LiggghtsBackend()
    runner = LiggghtsBackend(executable=base.executable, workdir=base.workdir, rolling_model=base.rolling_model,
                             template_ntry=base.template_ntry, plane_primitives=True)
    evals: list[tuple[float, float]] = []
    memo: dict[float, float] = {}

    def eff(e_in: float) -> float:
        e_in = float(e_in)
        if e_in not in memo:
            if len(evals) >= max_runs:
                raise BackendError(f"calibrate_restitution_mapping: more than max_runs={max_runs} LIGGGHTS runs.")
            val = flat_drop_restitution(runner, template, particle_material, wall_material, e_in, release_height_m,
                                        timestep_s)
            evals.append((e_in, float(val)))
            memo[e_in] = float(val)
        return memo[e_in] - e_target

    lo = max(e_target, 0.0500001)
    f_lo = eff(lo)
    if f_lo >= 0:
        return RestitutionCalibration(template.name, e_target, lo, f_lo + e_target, evals, True,
                                      "the body already rebounds with at least the target at e_input = e_target.")
    f_hi = eff(1.0)
    if f_hi < 0:
        return RestitutionCalibration(template.name, e_target, math.nan, f_hi + e_target, evals, False,
                                      f"even e_input = 1 gives only {f_hi + e_target:.4g}: no LIGGGHTS input "
                                      "restitution reaches the target for this body landing flat.")
    root = float(brentq(eff, lo, 1.0, xtol=xtol, maxiter=max_runs))
    achieved = eff(root) + e_target
    return RestitutionCalibration(template.name, e_target, root, achieved, evals, True, "")
