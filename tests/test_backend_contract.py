"""One contract every backend passes (mock, numba, liggghts when installed).

The scenes come from the virtual tests at reduced sizes, so that the mock (which answers
only scenes it recognises) takes part too.
"""

import math
import shutil

import numpy as np
import pytest

from backends import get_backend
from backends.base import Backend
from backends.result import RunResult
from doe_straw.virtual import get_test


def _backend(name):
    if name == "liggghts" and shutil.which("liggghts") is None:
        pytest.skip("liggghts binary not installed (apt-get install liggghts)")
    try:
        return get_backend(name)
    except ImportError as exc:  # backend package not built on this checkout
        pytest.skip(f"{name} backend not importable: {exc}")


BACKENDS = ["mock", "numba", pytest.param("liggghts", marks=pytest.mark.liggghts)]


@pytest.fixture(params=BACKENDS)
def backend(request):
    return _backend(request.param)


def test_backend_protocol(backend):
    assert isinstance(backend, Backend)
    assert isinstance(backend.name, str) and backend.name
    assert isinstance(backend.version(), str) and backend.version()
    assert backend.available() is True


def test_run_result_shapes_and_frames(backend):
    test = get_test("drop")
    scene = test.scene(options={"release_height_mm": 20.0, "record_interval_ms": 1.0})
    res = backend.run(scene, progress=False)
    assert isinstance(res, RunResult)
    nf = len(res.times_s)
    assert nf >= 3
    assert res.positions_m.shape == (nf, 1, 3)
    assert res.quaternions.shape == (nf, 1, 4)
    assert res.velocities_m_s.shape == (nf, 1, 3)
    assert res.angular_velocities_rad_s.shape == (nf, 1, 3)
    assert res.times_s[0] == 0.0 and np.all(np.diff(res.times_s) > 0)
    # first frame is the initial pose, last frame the end of the run
    np.testing.assert_allclose(res.positions_m[0, 0], scene.bodies[0].position_m, atol=1e-6)
    assert res.times_s[-1] == pytest.approx(scene.duration_s, rel=1e-3, abs=2 * scene.resolved_timestep_s())
    assert set(res.wall_forces_n) == {w.name for w in scene.walls}
    assert res.body_templates == ["straw"]
    np.testing.assert_allclose(np.linalg.norm(res.quaternions, axis=2), 1.0, atol=1e-6)
    d = res.diagnostics.to_dict()
    assert d["backend"] == backend.name and d["n_bodies"] == 1 and d["n_spheres"] == scene.templates["straw"].n_spheres
    assert d["steps"] > 0 and d["simulated_time_s"] > 0


def test_rebound_close_to_closed_form(backend):
    # h = e^2 H is the limit of a resolved contact (time step -> 0): at 2 % of the Rayleigh
    # time every backend must meet it within 3 %.  (LIGGGHTS at the default 20 % rebounds
    # 7 % low: its velocity-Verlet step evaluates the damping at the half-step velocity;
    # see docs/liggghts.md.)
    e, H = 0.5, 30.0
    out = get_test("drop").run(backend, params={"straw-steel.restitution": e},
                               options={"release_height_mm": H, "particle": "sphere", "rayleigh_fraction": 0.02})
    assert out.indices["rebound_height_mm"] == pytest.approx(e * e * H, rel=0.03)


def test_sphere_positions_follow_templates(backend):
    scene = get_test("drop").scene(options={"release_height_mm": 5.0})
    res = backend.run(scene, progress=False)
    c, r, owner = res.sphere_positions_m(scene.templates, frame=0)
    tpl = scene.templates["straw"]
    assert c.shape == (tpl.n_spheres, 3) and np.all(owner == 0)
    # a straw released flat: all sphere centres at the same height
    assert np.ptp(c[:, 2]) < 1e-9
    assert math.isclose(float(np.ptp(c[:, 1])), float(np.ptp(tpl.centres_m[:, 0])), rel_tol=1e-6)
