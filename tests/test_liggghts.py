"""Tests of the LIGGGHTS backend (backends/liggghts).

The first group needs no binary (lookup errors, dry runs, input translation).  Tests marked
``liggghts`` run the ``liggghts`` binary and are skipped with a reason when it is absent;
the slower ones are also marked ``slow``.  Reference values come with where they are from.
"""

from __future__ import annotations

import math
import shutil
from pathlib import Path

import numpy as np
import pytest

import straw_errors
from backends.liggghts import (ADAPTER_VERSION, LIGGGHTS_LIMITS, LiggghtsBackend, RestitutionCalibration, RestitutionMapping,
                               build_deck, calibrate_restitution_mapping, find_liggghts)
from backends.liggghts.reader import matrix_to_quaternion, reconstruct_body, rigid_fit
from backends.liggghts.script import ScriptOptions, plane_patch_in_box
from backends.result import quaternion_to_matrix
from backends.scene import (AtRest, Body, ContactParams, Material, Motion, PlaneWall, Record, RectangleWall, Scene,
                            Stage, clump_template, sphere_template, straw_cylinder)
from doe_straw.virtual import get_test

HAVE_LIGGGHTS = shutil.which("liggghts") is not None
_SKIP = pytest.mark.skipif(not HAVE_LIGGGHTS, reason="the liggghts binary is not installed "
                           "(Debian/Ubuntu: apt-get install liggghts)")


def needs_liggghts(func):
    """Mark a test as running the liggghts binary; skip it when the binary is absent."""
    return pytest.mark.liggghts(_SKIP(func))

STRAW = Material("straw", 0.4, 196.0, 1.0e6)        # BRIEF §1
STEEL = Material("steel", 0.3, 7865.0, 7.9e10)


def _plate_scene(template, bodies, e=0.5, mu=0.3, stages=None, walls=None, record=None, mu_r=0.0, **kw):
    return Scene(
        materials={"straw": STRAW, "steel": STEEL},
        contacts={("straw", "steel"): ContactParams(e, mu, mu_r), ("straw", "straw"): ContactParams(0.5, mu, mu_r)},
        templates={template.name: template},
        walls=walls if walls is not None else [PlaneWall("floor", "steel", (0, 0, 0), (0, 0, 1))],
        bodies=bodies, stages=stages or [Stage("run", 0.01)],
        domain_lo_m=(-0.2, -0.2, -0.05), domain_hi_m=(0.2, 0.2, 0.3),
        record=record or Record(interval_s=1e-3), **kw)


# --------------------------------------------------------------------------------------
# no binary needed
# --------------------------------------------------------------------------------------


def test_missing_binary_explicit_path_names_the_fix():
    sc = get_test("drop").scene(options={"particle": "sphere"})
    b = LiggghtsBackend(executable="/nonexistent/bin/liggghts")
    assert not b.available()
    with pytest.raises(straw_errors.BackendNotFoundError) as exc:
        b.run(sc)
    msg = str(exc.value)
    assert "apt-get install liggghts" in msg and "DOE_STRAW_LIGGGHTS" in msg and "/nonexistent/bin/liggghts" in msg
    assert isinstance(exc.value, FileNotFoundError)          # catchable as the builtin too


def test_lookup_order_env_var_then_path(monkeypatch, tmp_path):
    monkeypatch.setenv("DOE_STRAW_LIGGGHTS", str(tmp_path / "missing"))
    with pytest.raises(straw_errors.BackendNotFoundError, match="DOE_STRAW_LIGGGHTS"):
        find_liggghts()
    fake = tmp_path / "my-liggghts"
    fake.write_text("#!/bin/sh\necho 'LIGGGHTS (Version LIGGGHTS-PUBLIC 9.9.9, compiled x)'\n")
    fake.chmod(0o755)
    monkeypatch.setenv("DOE_STRAW_LIGGGHTS", str(fake))
    assert find_liggghts() == str(fake)
    assert find_liggghts(str(fake)) == str(fake)                 # explicit path first
    assert LiggghtsBackend().version() == f"LIGGGHTS-PUBLIC 9.9.9 (adapter {ADAPTER_VERSION})"
    assert LiggghtsBackend().liggghts_version() == "LIGGGHTS-PUBLIC 9.9.9"
    monkeypatch.delenv("DOE_STRAW_LIGGGHTS")
    monkeypatch.setenv("PATH", str(tmp_path / "empty"))
    with pytest.raises(straw_errors.BackendNotFoundError, match="not on PATH"):
        find_liggghts()


def test_bad_options_are_config_errors():
    with pytest.raises(straw_errors.ConfigError, match="rolling_model"):
        LiggghtsBackend(rolling_model="edem")
    with pytest.raises(straw_errors.ConfigError, match="mpi_ranks"):
        LiggghtsBackend(mpi_ranks=0)
    with pytest.raises(straw_errors.ConfigError, match="hook"):
        LiggghtsBackend(extra_commands={"middle": ["run 1"]})
    with pytest.raises(straw_errors.ConfigError, match="plane_primitives"):
        LiggghtsBackend(plane_primitives="always")


def test_dry_run_writes_script_meshes_and_fixes(tmp_path):
    # the quarter-pipe test: a multi-sphere straw and an STL mesh wall
    test = get_test("pipe-collision")
    b = LiggghtsBackend(dry_run=True, workdir=tmp_path)
    out = test.run(b)
    extra = out.result.diagnostics.extra
    assert extra["dry_run"] is True
    script = Path(extra["input_script"])
    text = script.read_text()
    # rice straw E = 2 G (1 + nu) = 2.8e6 Pa < 5e6; Q235 steel 2.05e11 Pa > 1e9 (BRIEF §1, §2)
    assert "soft_particles yes" in text and "hard_particles yes" in text
    assert "youngsModulus peratomtype 2800000.0 205400000000.0" in text
    for fix in ("particletemplate/multisphere", "particledistribution/discrete", "fix ms all multisphere",
                "mesh/surface/stress", "wall/gran model hertz tangential history rolling_friction cdt mesh",
                "fix gravity all gravity 9.81", "include bodies.in", "compute b_q all rigid property quat",
                "coefficientRestitution peratomtypepair 2", "dump frames all local"):
        assert fix in text, fix
    stl = list((script.parent / "meshes").glob("*.stl"))
    # the pipe and its end wall are two walls of the quarter-pipe twin
    assert sorted(p.read_text().split()[1] for p in stl) == ["end_wall", "pipe"]
    ins = (script.parent / "bodies.in").read_text()
    assert ins.count("fix ins") == 1 and "insert/pack" in ins and "orientation constant" in ins
    assert (script.parent / "templates").is_dir()
    # the result holds the initial frame only
    assert out.result.positions_m.shape == (1, 1, 3)


def test_write_inputs_sphere_scene_uses_a_data_file_and_plane_primitive(tmp_path):
    sc = get_test("drop").scene(options={"particle": "sphere"})
    script = LiggghtsBackend(plane_primitives=True).write_inputs(sc, tmp_path / "deck")
    text = script.read_text()
    assert "read_data bodies.data" in text and "fix integrate all nve/sphere" in text
    assert "primitive type 2 zplane 0" in text and "multisphere" not in text
    data = (script.parent / "bodies.data").read_text()
    assert "1 atoms" in data and "Velocities" in data


def test_planes_are_meshes_where_wall_forces_are_recorded():
    """Default ``plane_primitives="auto"``: a fixed axis-aligned plane is a mesh (its force is
    read back) when the scene records wall forces, a primitive when it does not."""
    sc = get_test("drop").scene(options={"particle": "sphere"})
    assert sc.record.wall_forces
    deck = build_deck(sc)
    assert deck.wall_kinds == {"plate": "mesh"} and deck.wall_force_columns["plate"] == [
        "f_w0_plate[1]", "f_w0_plate[2]", "f_w0_plate[3]"]
    text = deck.files["in.liggghts"]
    assert "primitive" not in text and "mesh/surface/stress file meshes/w0_plate.stl" in text
    # the plane cut to the domain box, in the plane z = 0
    v = [list(map(float, ln.split()[1:])) for ln in deck.files["meshes/w0_plate.stl"].splitlines()
         if ln.strip().startswith("vertex")]
    v = np.array(v)
    assert np.all(v[:, 2] == 0.0) and v[:, 0].min() == pytest.approx(sc.domain_lo_m[0], rel=1e-6)
    no_forces = get_test("drop").scene(options={"particle": "sphere"})
    no_forces.record = Record(interval_s=no_forces.record.interval_s, wall_forces=False)
    assert build_deck(no_forces).wall_kinds == {"plate": "primitive"}
    assert build_deck(no_forces, ScriptOptions(plane_primitives=False)).wall_kinds == {"plate": "mesh"}
    assert build_deck(sc, ScriptOptions(plane_primitives=True)).wall_force_columns == {"plate": None}
    # a plane on a face of the domain box cannot be a mesh: it stays a primitive, with a note
    tpl = sphere_template("ball", STRAW, 0.003)
    edge = _plate_scene(tpl, [Body("ball", (0, 0, 0.01))],
                        walls=[PlaneWall("floor", "steel", (0, 0, -0.05), (0, 0, 1))])
    deck = build_deck(edge)
    assert deck.wall_kinds == {"floor": "primitive"} and any("face of the domain box" in n for n in deck.notes)


def test_dry_run_stage_motions_and_at_rest_loop(tmp_path):
    b = LiggghtsBackend()
    plate = b.write_inputs(get_test("inclined-plate").scene(), tmp_path / "plate").read_text()
    # 10 deg/s about +y through the origin: period 36 s (LIGGGHTS wants a period)
    assert "move/mesh mesh w0_plate rotate origin 0 0 0 axis 0 1.0 0 period 36.0" in plate
    assert plate.index("fix mv1_0_plate") < plate.index("unfix mv1_0_plate")
    lift = b.write_inputs(get_test("lifting-cylinder").scene(options={"n_straws": 20}), tmp_path / "lift").read_text()
    assert lift.count("move/mesh") == 2 and lift.count("unfix mv") == 2
    assert "variable rest0 equal 0" in lift and "${ke_total} < 2e-08" in lift
    assert "mesh/surface/stress file meshes/w1_tube.stl" in lift
    # the floor plane is a mesh too (the scene records wall forces); the disc, tube and guide meshes
    assert "zplane" not in lift and "n_meshes 4" in lift


def test_restitution_limits_and_mapping(tmp_path):
    tpl = sphere_template("ball", STRAW, 0.003)
    sc = _plate_scene(tpl, [Body("ball", (0, 0, 0.01))], e=0.04)
    # LIGGGHTS 3.8 refuses e outside (0.05, 1] (src/global_properties.cpp, found by running it)
    assert LIGGGHTS_LIMITS["restitution_open_min"] == 0.05
    with pytest.raises(straw_errors.SceneError, match="0.05 < e <= 1"):
        build_deck(sc)
    sc = _plate_scene(tpl, [Body("ball", (0, 0, 0.01))], e=0.3)
    deck = build_deck(sc, ScriptOptions(restitution_mapping={("steel", "straw"): lambda e: 2 * e}))
    assert deck.contact_table[("steel", "straw")]["restitution"] == pytest.approx(0.6)
    assert deck.contact_table[("straw", "straw")]["restitution"] == pytest.approx(0.5)
    assert "coefficientRestitution peratomtypepair 2 0.5 0.6 0.6 0.5" in deck.files["in.liggghts"]
    deck = build_deck(sc, ScriptOptions(restitution_mapping=lambda e, pair: min(1.0, e + 0.1)))
    assert deck.contact_table[("straw", "straw")]["restitution"] == pytest.approx(0.6)
    with pytest.raises(straw_errors.SceneError, match="mapped from"):
        build_deck(sc, ScriptOptions(restitution_mapping=lambda e: 1.5))


def test_walls_outside_the_box_are_refused_before_running():
    """LIGGGHTS deletes mesh elements outside the box (warning) and stops when a moving mesh
    leaves it ("Mesh elements have been lost / left the domain", found by running it)."""
    tpl = sphere_template("ball", STRAW, 0.003)
    lid = RectangleWall("lid", "steel", (-0.05, -0.05, 0.1), (0.1, 0.0, 0.0), (0.0, 0.1, 0.0))
    sc = _plate_scene(tpl, [Body("ball", (0, 0, 0.01))], walls=[lid],
                      stages=[Stage("up", 0.5, motions={"lid": Motion.translate((0.0, 0.0, 1.0))})])
    with pytest.raises(straw_errors.SceneError, match="leaves the domain box"):
        build_deck(sc)
    big = RectangleWall("big", "steel", (-1.0, -1.0, 0.0), (2.0, 0.0, 0.0), (0.0, 2.0, 0.0))
    with pytest.raises(straw_errors.SceneError, match="outside the domain box"):
        build_deck(_plate_scene(tpl, [Body("ball", (0, 0, 0.01))], walls=[big]))


def test_rolling_models_in_script():
    sc = get_test("slope").scene()
    assert "rolling_friction epsd2" in build_deck(sc, ScriptOptions(rolling_model="epsd2")).files["in.liggghts"]
    text = build_deck(sc, ScriptOptions(rolling_model="none")).files["in.liggghts"]
    assert "rolling_friction" not in text and "coefficientRollingFriction" not in text


def test_restitution_mapping_table_interpolates():
    cal = [RestitutionCalibration("s", 0.2, 0.5, 0.2, converged=True),
           RestitutionCalibration("s", 0.4, 0.9, 0.4, converged=True)]
    m = RestitutionMapping(cal, pairs=[("straw", "steel")])
    assert m(0.3, ("steel", "straw")) == pytest.approx(0.7)
    assert m(0.3, ("straw", "straw")) == 0.3
    with pytest.raises(straw_errors.ConfigError, match="calibrated for e in"):
        m(0.5, ("steel", "straw"))


def test_plane_patch_is_cut_to_the_box():
    w = PlaneWall("tilted", "steel", (0, 0, 0.01), (0.3, 0.0, 1.0))
    m = plane_patch_in_box(w, (-0.1, -0.1, -0.1), (0.1, 0.1, 0.1))
    assert np.all(np.abs(m.vertices_m) <= 0.1)
    n = np.asarray(w.normal) / np.linalg.norm(w.normal)
    assert np.allclose((m.vertices_m - w.point_m) @ n, 0.0, atol=1e-12)
    p = m.vertices_m[m.triangles]
    nrm = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    assert np.all(nrm @ n > 0)


def test_rigid_fit_and_reconstruction_from_spheres():
    tpl = clump_template("L", STRAW, [[0, 0, 0], [0.004, 0, 0], [0.008, 0, 0], [0, 0.004, 0]],
                         [0.003, 0.003, 0.003, 0.002], resolution=32)
    rng = np.random.default_rng(3)
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    R = quaternion_to_matrix(q)
    c = np.array([0.01, -0.02, 0.03])
    v = np.array([0.1, 0.2, -0.3])
    w = np.array([3.0, -1.0, 2.0])
    r = tpl.centres_m @ R.T
    fit = reconstruct_body(tpl.centres_m, c + r, v + np.cross(w, r))
    assert np.allclose(fit["position_m"], c, atol=1e-12)
    assert np.allclose(quaternion_to_matrix(fit["quaternion"]), R, atol=1e-10)
    assert np.allclose(fit["velocity_m_s"], v, atol=1e-10)
    assert np.allclose(fit["angular_velocity_rad_s"], w, atol=1e-8)
    # collinear straw spheres: the spin about the axis comes from the atoms' omega
    s = straw_cylinder("s", STRAW, 0.01, 0.0055)
    r = s.centres_m @ R.T
    fit = reconstruct_body(s.centres_m, c + r, v + np.cross(w, r), np.tile(w, (s.n_spheres, 1)), R)
    assert np.allclose(fit["angular_velocity_rad_s"], w, atol=1e-8)
    assert np.allclose(fit["position_m"], c, atol=1e-12)
    R2, t2, rms = rigid_fit(s.centres_m, c + r, np.eye(3))
    assert rms < 1e-12 and np.allclose(R2 @ [1, 0, 0], R @ [1, 0, 0], atol=1e-10)
    assert np.allclose(quaternion_to_matrix(matrix_to_quaternion(R)), R)


# --------------------------------------------------------------------------------------
# LIGGGHTS runs
# --------------------------------------------------------------------------------------


@needs_liggghts
def test_version_from_banner():
    b = LiggghtsBackend()
    assert b.available()
    assert b.version().startswith("LIGGGHTS-PUBLIC 3.")
    assert b.version() == f"{b.liggghts_version()} (adapter {ADAPTER_VERSION})"


@needs_liggghts
def test_error_line_becomes_external_program_error(tmp_path):
    sc = get_test("drop").scene(options={"particle": "sphere", "release_height_mm": 5.0})
    b = LiggghtsBackend(extra_commands=["fix broken all no/such/style 1 2"], workdir=tmp_path)
    with pytest.raises(straw_errors.ExternalProgramError) as exc:
        b.run(sc)
    err = exc.value
    assert err.line.startswith("ERROR") and "no/such/style" in err.line
    assert Path(err.log_path).is_file() and err.log_path in str(err)


def _lost_atoms_error(n_bodies, spheres_left):
    """The adapter's error for a "Lost atoms" line after one thermo line of ``n_bodies`` 5-sphere
    straws; the line as LIGGGHTS 3.8 prints it, the remaining count twice."""
    tpl = straw_cylinder("s", STRAW, 0.01, 0.0055)
    bodies = [Body("s", (0.02 * k, 0.0, 0.01)) for k in range(n_bodies)]
    deck = build_deck(_plate_scene(tpl, bodies, stages=[Stage("run", 0.05)]))
    n = n_bodies * tpl.n_spheres
    line = " ".join({"step": "40", "atoms": str(n)}.get(c, "0") for c in deck.thermo_columns)
    text = (f"Step {' '.join(deck.thermo_columns[1:])}\n{line}\n"
            f"ERROR: Lost atoms: original {spheres_left} current {spheres_left} (./src/thermo.cpp:445)\n")
    err = LiggghtsBackend._lost_atoms(text.strip().split("\n")[-1], text, Path("log.liggghts"), deck)
    return n, deck, err


def test_lost_atoms_of_many_bodies_is_called_a_blow_up():
    # 30 of 50 spheres gone at once: more than one straw's five, so not one body flying out
    n, deck, err = _lost_atoms_error(10, 20)
    assert isinstance(err, straw_errors.SimulationDiverged) and err.cause == "left_domain"
    msg = str(err)
    assert f"30 of {n} spheres left the domain box after step 40" in msg
    assert f"by step {40 + deck.thermo_every}" in msg
    assert "numerical blow-up" in msg and "rayleigh_fraction" in msg and "flew out" not in msg
    assert err.step == 40 and err.time_s == pytest.approx(40 * deck.timestep_s)


def test_lost_atoms_of_one_body_names_both_causes():
    n, _, err = _lost_atoms_error(10, 45)
    msg = str(err)
    assert f"5 of {n} spheres left" in msg
    assert "flew out of the box (enlarge the scene's domain)" in msg and "rayleigh_fraction" in msg
    assert "numerical blow-up" not in msg


@needs_liggghts
def test_body_leaving_the_domain_is_simulation_diverged():
    tpl = sphere_template("ball", STRAW, 0.003)
    sc = _plate_scene(tpl, [Body("ball", (0.0, 0.0, 0.05), velocity_m_s=(5.0, 0.0, 0.0))],
                      stages=[Stage("fly", 0.2)])
    with pytest.raises(straw_errors.SimulationDiverged) as exc:
        LiggghtsBackend().run(sc)
    assert exc.value.cause == "left_domain" and 0 < exc.value.time_s < 0.2


@needs_liggghts
@pytest.mark.parametrize("height_mm", [70.0, 20.0])
def test_sphere_drop_rebound_height(height_mm):
    """h = e^2 H (BRIEF §2: the Hertz damping gives the input e at any speed), within 3 %.

    LIGGGHTS needs a finer time step than the default 20 % of the Rayleigh time for this:
    at 20 % the contact takes about 11 steps and the rebound is up to 7 % low (measured);
    at 2 % it is within 1-2 %."""
    test = get_test("drop")
    opts = test.resolve_options({"particle": "sphere", "release_height_mm": height_mm, "record_interval_ms": 0.1})
    sc = test.scene(None, None, opts)
    sc.rayleigh_fraction = 0.02
    res = LiggghtsBackend().run(sc)
    ind = test.analyse(sc, res, opts)
    e = sc.meta["parameters"]["straw-steel.restitution"]
    assert ind["rebound_height_mm"] == pytest.approx(e * e * height_mm, rel=0.03)


@needs_liggghts
def test_multisphere_insertion_poses_match():
    """Every body starts where realize_bodies puts it: centre of mass and spheres within
    1e-8 m (the insertion region is 1 nm wide), orientation within 1e-6 rad, and with the
    template's mass and inertia (kinetic energy of the given v and omega); free flight keeps
    v and the angular momentum."""
    tpl = clump_template("L", STRAW, [[0, 0, 0], [0.004, 0, 0], [0.008, 0, 0], [0, 0.004, 0]],
                         [0.003, 0.003, 0.003, 0.002], resolution=32)
    rng = np.random.default_rng(7)
    bodies = []
    for k in range(6):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        bodies.append(Body("L", (0.03 * (k - 2.5), 0.0, 0.05), tuple(q), (0.1, 0.0, 0.0), (0.0, 0.0, 2.0 * k)))
    sc = _plate_scene(tpl, bodies, stages=[Stage("fly", 0.002)], gravity_m_s2=(0.0, 0.0, 0.0))
    res = LiggghtsBackend().run(sc)
    chk = res.diagnostics.extra["pose_check"]
    assert chk["max_com_error_m"] < 1e-8
    assert chk["max_orientation_error_rad"] < 1e-6
    assert chk["max_sphere_error_m"] < 1e-8
    assert np.allclose(res.quaternions[0], [b.quaternion for b in bodies], atol=1e-7)
    assert np.allclose(res.angular_velocities_rad_s[0], [b.angular_velocity_rad_s for b in bodies], atol=1e-9)
    ke = 0.0
    for b in bodies:
        R = quaternion_to_matrix(b.quaternion)
        w = np.asarray(b.angular_velocity_rad_s)
        ke += 0.5 * tpl.mass_kg * 0.01 + 0.5 * w @ (R @ np.diag(tpl.inertia_kg_m2) @ R.T) @ w
    assert res.kinetic_energy_j[0] == pytest.approx(ke, rel=1e-6)
    # free flight: v constant, the centre of mass moves by v t; angular momentum kept
    assert np.allclose(res.positions_m[-1, :, 0] - res.positions_m[0, :, 0], 0.1 * res.times_s[-1], atol=1e-9)
    def angular_momentum(f, i):
        R = quaternion_to_matrix(res.quaternions[f, i])
        return R @ np.diag(tpl.inertia_kg_m2) @ R.T @ res.angular_velocities_rad_s[f, i]

    for i in range(len(bodies)):
        assert np.allclose(angular_momentum(-1, i), angular_momentum(0, i), rtol=1e-6, atol=1e-15)
    assert chk["final_fit_vs_rigid_position_m"] < 1e-8


@needs_liggghts
def test_mesh_wall_force_and_translation():
    """A straw resting on a mesh plate presses with its weight; a translating plate carries it
    along (friction) and stops carrying it when its motion stops."""
    tpl = straw_cylinder("straw", STRAW, 0.01, 0.0055)
    plate = RectangleWall("plate", "steel", (-0.1, -0.1, 0.0), (0.2, 0.0, 0.0), (0.0, 0.2, 0.0))
    stages = [Stage("settle", 0.1),
              Stage("carry", 0.1, motions={"plate": Motion.translate((0.05, 0.0, 0.0), start_s=0.02, stop_s=0.08)})]
    sc = _plate_scene(tpl, [Body("straw", (0.0, 0.0, 0.00275))], e=0.3, mu=0.5, walls=[plate], stages=stages,
                      record=Record(interval_s=0.01))
    res = LiggghtsBackend().run(sc)
    t = res.times_s
    fz = res.wall_forces_n["plate"][:, 2]
    k = np.argmin(np.abs(t - 0.1))
    # force of the particle on the wall: its weight, downwards
    assert fz[k] == pytest.approx(-tpl.mass_kg * 9.81, rel=0.02)
    moved = res.positions_m[-1, 0, 0] - res.positions_m[0, 0, 0]
    assert moved == pytest.approx(0.05 * 0.06, rel=0.05)
    assert abs(res.velocities_m_s[-1, 0, 0]) < 1e-3
    assert res.diagnostics.stage_end_s == pytest.approx([0.1, 0.2], abs=1e-4)


@needs_liggghts
@pytest.mark.parametrize("plane_primitives", ["auto", True])
def test_plane_wall_force_mesh_or_nan(plane_primitives):
    """A straw resting on a PlaneWall floor: written as a mesh (the default when the scene
    records wall forces) the floor's force is the straw's weight, downwards (statics); as a
    plane primitive LIGGGHTS gives no force and the result says so with NaN."""
    tpl = straw_cylinder("straw", STRAW, 0.01, 0.0055)
    sc = _plate_scene(tpl, [Body("straw", (0.0, 0.0, 0.00275))], e=0.3, mu=0.5, stages=[Stage("rest", 0.05)],
                      record=Record(interval_s=0.01))
    res = LiggghtsBackend(plane_primitives=plane_primitives).run(sc)
    extra = res.diagnostics.extra
    f = res.wall_forces_n["floor"]
    assert f.shape == (len(res.times_s), 3)
    if plane_primitives is True:
        assert extra["wall_kinds"] == {"floor": "primitive"}
        assert extra["wall_forces_available"] == {"floor": False}
        assert np.all(np.isnan(f)) and any("NaN" in n for n in extra["notes"])
    else:
        assert extra["wall_kinds"] == {"floor": "mesh"}
        assert extra["wall_forces_available"] == {"floor": True}
        assert f[-1] == pytest.approx([0.0, 0.0, -tpl.mass_kg * 9.81], rel=0.02, abs=1e-9 * tpl.mass_kg)
    assert extra["adapter_version"] == ADAPTER_VERSION


@needs_liggghts
def test_inclined_plate_wall_force_is_the_normal_weight():
    """Inclined plate (plate mesh, floor plane as a mesh): before sliding the row presses on
    the tilted plate with m g cos(alpha), within 2 %, and the floor (not reached) is a measured
    zero; with plane primitives the floor's force is NaN."""
    test = get_test("inclined-plate")
    # 30 deg/s to 16 deg (short run); sliding starts near atan(0.366) = 20 deg
    opts = {"tilt_rate_deg_s": 30.0, "max_angle_deg": 16.0, "settle_s": 0.05, "record_interval_ms": 5.0}
    sc = test.scene(options=opts)
    res = LiggghtsBackend().run(sc)
    extra = res.diagnostics.extra
    assert extra["wall_kinds"] == {"plate": "mesh", "floor": "mesh"}
    assert extra["wall_forces_available"] == {"plate": True, "floor": True}
    assert np.all(res.wall_forces_n["floor"] == 0.0)
    rate, t0 = sc.meta["tilt_rate_rad_s"], sc.meta["tilt_start_s"]
    f = int(np.argmin(np.abs(res.times_s - (t0 + math.radians(15.0) / rate))))
    alpha = rate * (res.times_s[f] - t0)
    mu = sc.meta["parameters"]["straw-steel.static_friction"]
    assert math.radians(14.0) < alpha < math.radians(16.0) and math.tan(alpha) < 0.8 * mu
    # still at rest on the plate: its position in the plate frame is that at the tilt start
    f0 = int(np.argmin(np.abs(res.times_s - t0)))
    c, s_ = math.cos(alpha), math.sin(alpha)
    back = np.array([[c, 0.0, -s_], [0.0, 1.0, 0.0], [s_, 0.0, c]])      # rotation by -alpha about +y
    assert np.allclose(back @ res.positions_m[f, 0], res.positions_m[f0, 0], atol=1e-5)
    # closed-form statics of a body at rest on a plane tilted by alpha: normal force m g cos(alpha)
    weight = sc.templates["row"].mass_kg * float(np.linalg.norm(sc.gravity_m_s2))
    normal = np.array([s_, 0.0, c])                  # plate normal after the tilt about +y
    pressing = -float(res.wall_forces_n["plate"][f] @ normal)       # force on the wall points into it
    assert pressing == pytest.approx(weight * c, rel=0.02)
    # plane primitives: the floor's force is not available
    prim = LiggghtsBackend(plane_primitives=True).run(test.scene(options={**opts, "max_angle_deg": 1.0}))
    assert prim.diagnostics.extra["wall_forces_available"] == {"plate": True, "floor": False}
    assert np.all(np.isnan(prim.wall_forces_n["floor"])) and np.all(np.isfinite(prim.wall_forces_n["plate"]))


@needs_liggghts
def test_at_rest_stage_with_a_motion_inside_it():
    """A stage with an at-rest stop and a wall motion that starts and stops inside it: the
    motion's fix is removed whether or not the stage ended early, and the stage ends at rest
    only after the plate has stopped."""
    tpl = straw_cylinder("straw", STRAW, 0.01, 0.0055)
    plate = RectangleWall("plate", "steel", (-0.1, -0.1, 0.0), (0.2, 0.0, 0.0), (0.0, 0.2, 0.0))
    stages = [Stage("carry", 1.0, motions={"plate": Motion.translate((0.05, 0.0, 0.0), start_s=0.02, stop_s=0.06)},
                    stop=AtRest(1e-12, min_time_s=0.03, check_interval_s=0.005)),
              Stage("after", 0.01)]
    sc = _plate_scene(tpl, [Body("straw", (0.0, 0.0, 0.00275))], e=0.3, mu=0.5, walls=[plate], stages=stages,
                      record=Record(interval_s=0.005))
    res = LiggghtsBackend().run(sc)
    end = res.diagnostics.stage_end_s
    assert 0.06 < end[0] < 0.5 and end[1] == pytest.approx(end[0] + 0.01, abs=1e-4)
    assert res.positions_m[-1, 0, 0] - res.positions_m[0, 0, 0] == pytest.approx(0.05 * 0.04, rel=0.05)


@needs_liggghts
def test_straw_at_rest_on_a_plate_stays_at_rest():
    """No creep without rolling friction: the spheres sit exactly on the template around the
    centre of mass (``use_density``; with ``use_volume`` LIGGGHTS re-centres the spheres on a
    Monte-Carlo estimate of the union's centre of mass, 1-3 um off, and the eccentric weight
    rolled the straw at 1.2 rad/s after 1 s, measured)."""
    tpl = straw_cylinder("straw", STRAW, 0.01, 0.0055)
    plate = RectangleWall("plate", "steel", (-0.1, -0.1, 0.0), (0.2, 0.0, 0.0), (0.0, 0.2, 0.0))
    sc = _plate_scene(tpl, [Body("straw", (0.0, 0.0, 0.00275))], e=0.3, mu=0.5, walls=[plate],
                      stages=[Stage("rest", 0.5)], record=Record(interval_s=0.1))
    res = LiggghtsBackend().run(sc)
    assert np.abs(res.angular_velocities_rad_s[-1]).max() < 1e-6
    assert np.abs(res.positions_m[-1, 0, :2] - res.positions_m[0, 0, :2]).max() < 1e-8


@needs_liggghts
def test_inclined_plate_sliding_angle():
    """Sliding onset of the glued straw row at atan(mu_s) (BRIEF §2), within 1 deg."""
    out = get_test("inclined-plate").run(LiggghtsBackend(), options={"max_angle_deg": 25.0, "settle_s": 0.05})
    mu = out.parameters["straw-steel.static_friction"]
    assert out.indices["sliding_angle_deg"] == pytest.approx(math.degrees(math.atan(mu)), abs=1.0)


@needs_liggghts
def test_at_rest_stop_ends_the_stage_early():
    out = get_test("slope").run(LiggghtsBackend(), options={"max_time_s": 3.0})
    d = out.result.diagnostics
    assert d.at_rest and d.stage_end_s[-1] < 2.0
    assert out.result.kinetic_energy_j[-1] < 1e-11
    assert math.isfinite(out.indices["rolling_distance_mm"])


@pytest.mark.liggghts
@pytest.mark.skipif(not HAVE_LIGGGHTS or shutil.which("mpirun") is None,
                    reason="needs the liggghts binary and mpirun")
def test_mpi_for_spheres_and_serial_for_multisphere():
    test = get_test("drop")
    opts = {"particle": "sphere", "release_height_mm": 20.0}
    serial = test.run(LiggghtsBackend(), options=opts).indices["rebound_height_mm"]
    b2 = LiggghtsBackend(mpi_ranks=2)
    out = test.run(b2, options=opts)
    assert "mpirun" in out.result.diagnostics.extra["command"]
    assert out.indices["rebound_height_mm"] == pytest.approx(serial, rel=1e-6)
    with pytest.warns(RuntimeWarning, match="run serial"):
        out = test.run(b2, options={"release_height_mm": 5.0})
    assert "mpirun" not in out.result.diagnostics.extra["command"]


# the seven virtual tests with reduced options (sizes cut so that each runs in seconds)
REDUCED = {
    "drop": ({}, False),
    "pipe-collision": ({}, False),
    "pair-collision": ({}, False),
    "inclined-plate": ({"max_angle_deg": 25.0, "settle_s": 0.05}, False),
    "slope": ({"max_time_s": 2.0}, False),
    # the pile must span several sphere diameters for the profile fit: an 80 mm disc
    "lifting-cylinder": ({"n_straws": 400, "n_spheres": 3, "tube_inner_diameter_mm": 80.0, "tube_height_mm": 40.0,
                          "lift_speed_m_s": 0.1, "fill_max_s": 0.4, "settle_max_s": 0.4,
                          "min_apex_ratio": 0.0}, True),  # may keep a flat top (docs/validation.md 4.5)
    "side-plate": ({"n_straws": 60, "box_length_mm": 50.0, "box_width_mm": 25.0, "fill_height_mm": 20.0,
                    "lift_speed_m_s": 0.2, "fill_max_s": 0.4, "settle_max_s": 0.3}, False),
}


@needs_liggghts
@pytest.mark.parametrize("name", [pytest.param(n, marks=[pytest.mark.slow] if REDUCED[n][1] else [])
                                  for n in REDUCED])
def test_virtual_tests_run_on_liggghts(name):
    out = get_test(name).run(LiggghtsBackend(), options=REDUCED[name][0])
    assert out.backend == "liggghts"
    assert out.diagnostics["backend_version"].startswith("LIGGGHTS")
    assert out.diagnostics["backend_version"].endswith(f"(adapter {ADAPTER_VERSION})")
    first = out.indices[get_test(name).indices[0]]
    assert math.isfinite(first), out.indices


@needs_liggghts
def test_restitution_mapping_for_a_flat_straw():
    """LIGGGHTS' 5-sphere straw dropped flat with e = 0.357 rebounds with about 0.03; the
    calibrated input restores the target within the root tolerance."""
    tpl = straw_cylinder("straw", STRAW, 0.01, 0.0055)
    cal = calibrate_restitution_mapping(tpl, 0.357, STRAW, STEEL)
    assert cal.converged, cal.summary()
    assert cal.evaluations[0][1] < 0.1
    assert cal.e_achieved == pytest.approx(0.357, abs=0.01)
    assert 0.357 < cal.e_input <= 1.0
