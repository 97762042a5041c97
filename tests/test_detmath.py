"""backends.detmath: machine-independent arithmetic against exact references.

References: mpmath at 200 bits (sine, cosine, the split of pi/2) and the closed forms of the
functions; the ulp bound is the module's stated accuracy.
"""

from __future__ import annotations

import math

import mpmath
import numpy as np
import pytest

from backends import detmath as D

MP = mpmath.MPContext()
MP.prec = 200


def _ulps(got: float, exact) -> float:
    ref = float(exact)
    return abs(float(MP.mpf(got) - exact)) / math.ulp(ref if ref != 0 else 5e-324)


def test_pi_over_two_split_is_exact_to_the_tail():
    # each head has at most 33 significant bits, so k * head is exact for |k| < 2**20
    for head in (D.PIO2_1, D.PIO2_2):
        m, _ = math.frexp(head)
        assert (m * 2**33).is_integer()
    total = MP.mpf(D.PIO2_1) + MP.mpf(D.PIO2_2) + MP.mpf(D.PIO2_3)
    assert abs(total - MP.pi / 2) < MP.mpf(2) ** -120


@pytest.mark.parametrize("lo, hi", [(-4.0, 4.0), (-1e-3, 1e-3), (-1000.0, 1000.0)])
def test_sin_cos_within_two_ulp(lo, hi):
    xs = np.random.default_rng(7).uniform(lo, hi, 3000)
    xs = np.concatenate([xs, np.arange(-12, 13) * math.pi / 4])
    worst = max(max(_ulps(D.sin(float(x)), MP.sin(float(x))), _ulps(D.cos(float(x)), MP.cos(float(x))))
                for x in xs)
    assert worst <= 2.0


def test_array_forms_equal_the_scalars_and_keep_the_shape():
    a = np.random.default_rng(1).uniform(-7, 7, (4, 5))
    s, c = D.sin_array(a), D.cos_array(a)
    assert s.shape == (4, 5)
    assert all(s.flat[i] == D.sin(float(a.flat[i])) and c.flat[i] == D.cos(float(a.flat[i])) for i in range(a.size))


def test_scalar_functions_are_correctly_rounded_values():
    for x in (0.1, 0.357, 0.9):
        assert D.log(x) == float(MP.log(x))
        assert D.acos(x) == float(MP.acos(x)) and D.asin(x) == float(MP.asin(x))
    assert D.atan2(1.0, -1.0) == pytest.approx(3 * math.pi / 4, rel=1e-16)
    assert D.tan(math.pi / 8) == pytest.approx(math.sqrt(2) - 1, rel=1e-15)
    assert D.exp(1.0) == pytest.approx(math.e, rel=1e-16)


def test_vector_helpers_match_the_definitions():
    rng = np.random.default_rng(2)
    a, b = rng.normal(size=(6, 3)), rng.normal(size=(6, 3))
    rot = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    np.testing.assert_allclose(D.dot_rows(a, b), np.sum(a * b, axis=1), rtol=1e-14)
    np.testing.assert_allclose(D.row_norms(a), np.linalg.norm(a, axis=1), rtol=1e-14)
    np.testing.assert_allclose(D.rotate_rows(a, rot), a @ rot.T, rtol=1e-13, atol=1e-15)
    np.testing.assert_allclose(D.matmul3(rot, rot.T), np.eye(3), atol=1e-15)
    assert D.norm3((3.0, 4.0, 12.0)) == 13.0
    assert D.hypot(3.0, 4.0) == 5.0


def test_eigh3_diagonalises_and_orders():
    rng = np.random.default_rng(4)
    for _ in range(20):
        m = rng.normal(size=(3, 3))
        m = m + m.T
        w, v = D.eigh3(m)
        assert np.all(np.diff(w) >= 0)
        np.testing.assert_allclose(v @ np.diag(w) @ v.T, m, atol=1e-13)
        np.testing.assert_allclose(v.T @ v, np.eye(3), atol=1e-14)
        np.testing.assert_allclose(w, np.linalg.eigvalsh(m), atol=1e-13)
    # an axisymmetric tensor (a straw): the distinct axis is found exactly
    w, v = D.eigh3(np.diag([3.0, 1.0, 1.0]))
    assert list(w) == [1.0, 1.0, 3.0] and abs(v[0, 2]) == 1.0
