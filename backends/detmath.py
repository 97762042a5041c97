"""Arithmetic that gives the same bits on every machine.

A granular heap is chaotic: a difference in the last bit of one initial position grows into
another pile within a fraction of a second.  So everything that builds a run's state, and
every operation of the engine's loops, must round the same way whatever the CPU.  Three
things in a stock Python stack do not:

* BLAS: ``np.linalg.norm``, ``@``, ``np.dot`` and LAPACK go through OpenBLAS, which picks its
  kernels (and so its summation order) by CPU (measured: ``OPENBLAS_CORETYPE=Prescott``
  changes packed quaternions in their last bit);
* NumPy's SIMD dispatch: transcendental ufuncs (``np.sin``, ``np.exp``, ``np.tanh`` ...) have
  AVX2/AVX-512 variants that round differently from the scalar path (measured for float32 sin,
  cos, exp, log and float64 tanh with ``NPY_DISABLE_CPU_FEATURES=X86_V3``);
* the C math library: glibc selects FMA or non-FMA builds of ``sin``, ``cos``, ``exp``,
  ``log``, ``pow``, ``atan2``, ``acos`` by CPU (measured: ``GLIBC_TUNABLES`` that hide FMA
  change ``math.sin`` on 200 000 arguments).  Python's ``math`` module and Numba's compiled
  ``math.sin`` both call it.

IEEE 754 requires ``+ - * /`` and ``sqrt`` to be correctly rounded, so any fixed sequence of
them gives the same bits everywhere (Numba does not fuse multiply-adds unless ``fastmath`` is
on).  This module builds on that alone:

* :func:`sin`, :func:`cos` (and array forms): Cody-Waite reduction by pi/2 with a three-part
  constant, then Taylor polynomials to degree 19 on [-pi/4, pi/4]; within 2 ulp of the
  correctly rounded value (tested).  Compiled with Numba, so the engine's loops use them too.
* :func:`log`, :func:`acos`, :func:`asin`, :func:`atan2`, :func:`tan`, :func:`exp`: scalar
  functions evaluated by mpmath (arbitrary-precision integer arithmetic, rounded to double),
  for the few calls made while a scene is built.
* norms, dot products and rotations of 3-vectors written out in a fixed order.

NumPy's element-wise ``+ - * /``, ``sqrt``, ``np.cross``, ``np.linspace`` and the random
generator's uniform draws are exact and need nothing here.  The normal deviates of
``Generator.standard_normal`` call the C library's ``exp``/``log`` only in the ziggurat's
rejection tests, where a last-bit difference changes an accept/reject decision only if a
uniform draw lands within one ulp of the boundary (probability of order 1e-16 per draw).
"""

from __future__ import annotations

import math

import mpmath
import numpy as np
from numba import njit

__all__ = ["sin", "cos", "sin_array", "cos_array", "log", "exp", "acos", "asin", "atan2", "tan", "hypot",
           "norm3", "row_norms", "normalize_rows", "dot_rows", "rotate_rows", "matmul3", "matvec3"]

# pi/2 split into two 33-bit heads and a tail: k * head is exact for |k| < 2**20, so the
# reduced argument x - k pi/2 is accurate to about 1e-31 for |x| < 1.6e6 (derived from pi at
# 300 bits with mpmath; tests/test_detmath.py re-derives them)
PIO2_1 = 1.5707963267341256
PIO2_2 = 6.077100506303966e-11
PIO2_3 = 2.0222662487959506e-21
TWO_OVER_PI = 0.6366197723675814
# Taylor coefficients 1/n! (CPython's int / int is correctly rounded)
_S = tuple((1 / math.factorial(2 * k + 1)) * (-1 if k % 2 else 1) for k in range(1, 10))   # x^3 .. x^19
_C = tuple((1 / math.factorial(2 * k)) * (-1 if k % 2 else 1) for k in range(2, 11)) # x^4 .. x^20
S3, S5, S7, S9, S11, S13, S15, S17, S19 = _S
C4, C6, C8, C10, C12, C14, C16, C18, C20 = _C


@njit(cache=True)
def _reduce(x):
    k = math.floor(x * TWO_OVER_PI + 0.5)
    r = ((x - k * PIO2_1) - k * PIO2_2) - k * PIO2_3
    return r, int(k) & 3


@njit(cache=True)
def _sin_poly(r):
    s = r * r
    p = S19
    p = p * s + S17
    p = p * s + S15
    p = p * s + S13
    p = p * s + S11
    p = p * s + S9
    p = p * s + S7
    p = p * s + S5
    p = p * s + S3
    return r + r * (s * p)


@njit(cache=True)
def _cos_poly(r):
    s = r * r
    p = C20
    p = p * s + C18
    p = p * s + C16
    p = p * s + C14
    p = p * s + C12
    p = p * s + C10
    p = p * s + C8
    p = p * s + C6
    p = p * s + C4
    return (1.0 - 0.5 * s) + (s * s) * p


@njit(cache=True)
def sin(x):
    """sin(x) for finite float x, the same bits on every machine (within 2 ulp of exact)."""
    if x == 0.0:
        return x
    r, q = _reduce(x)
    if q == 0:
        return _sin_poly(r)
    if q == 1:
        return _cos_poly(r)
    if q == 2:
        return -_sin_poly(r)
    return -_cos_poly(r)


@njit(cache=True)
def cos(x):
    """cos(x) for finite float x, the same bits on every machine (within 2 ulp of exact)."""
    r, q = _reduce(x)
    if q == 0:
        return _cos_poly(r)
    if q == 1:
        return -_sin_poly(r)
    if q == 2:
        return -_cos_poly(r)
    return _sin_poly(r)


@njit(cache=True)
def _sin_array(a, out):
    for i in range(a.shape[0]):
        out[i] = sin(a[i])


@njit(cache=True)
def _cos_array(a, out):
    for i in range(a.shape[0]):
        out[i] = cos(a[i])


def sin_array(a) -> np.ndarray:
    """Element-wise :func:`sin` of an array (any shape), float64."""
    a = np.asarray(a, float)
    out = np.empty(a.size)
    _sin_array(np.ascontiguousarray(a).reshape(-1), out)
    return out.reshape(a.shape)


def cos_array(a) -> np.ndarray:
    """Element-wise :func:`cos` of an array (any shape), float64."""
    a = np.asarray(a, float)
    out = np.empty(a.size)
    _cos_array(np.ascontiguousarray(a).reshape(-1), out)
    return out.reshape(a.shape)


# --- scalar functions by arbitrary-precision arithmetic --------------------------------------
_MP = mpmath.MPContext()
_MP.prec = 53


def log(x: float) -> float:
    """Natural logarithm of a float > 0, rounded to double by mpmath."""
    return float(_MP.log(float(x)))


def exp(x: float) -> float:
    """e**x, rounded to double by mpmath."""
    return float(_MP.exp(float(x)))


def acos(x: float) -> float:
    """arccos of x in [-1, 1], rad."""
    return float(_MP.acos(float(x)))


def asin(x: float) -> float:
    """arcsin of x in [-1, 1], rad."""
    return float(_MP.asin(float(x)))


def atan2(y: float, x: float) -> float:
    """Angle of the point (x, y), rad in (-pi, pi]."""
    return float(_MP.atan2(float(y), float(x)))


def tan(x: float) -> float:
    """tan(x), rad."""
    return float(_MP.tan(float(x)))


def hypot(x, y):
    """sqrt(x^2 + y^2) by IEEE operations (element-wise for arrays)."""
    return np.sqrt(x * x + y * y) if isinstance(x, np.ndarray) or isinstance(y, np.ndarray) \
        else math.sqrt(x * x + y * y)


# --- 3-vectors ---------------------------------------------------------------------------------
def norm3(v) -> float:
    """Euclidean norm of a vector of 3 (or 4) components, summed in index order."""
    s = 0.0
    for c in v:
        c = float(c)
        s = s + c * c
    return math.sqrt(s)


def dot_rows(a, b) -> np.ndarray:
    """Row-wise dot products of arrays (..., k) summed in index order, (...,)."""
    a = np.asarray(a, float)
    b = np.asarray(b, float)
    out = a[..., 0] * b[..., 0]
    for i in range(1, a.shape[-1]):
        out = out + a[..., i] * b[..., i]
    return out


def row_norms(a) -> np.ndarray:
    """Norms of the rows of an array (..., k), (...,)."""
    return np.sqrt(dot_rows(a, a))


def normalize_rows(a) -> np.ndarray:
    """Rows scaled to unit length (rows of zeros give NaN)."""
    a = np.asarray(a, float)
    return a / row_norms(a)[..., None]


def rotate_rows(points, rot) -> np.ndarray:
    """``points @ rot.T`` for points (..., 3) and one 3 x 3 matrix, summed in index order."""
    p = np.asarray(points, float)
    r = np.asarray(rot, float)
    out = np.empty(p.shape)
    for i in range(3):
        out[..., i] = (p[..., 0] * r[i, 0] + p[..., 1] * r[i, 1]) + p[..., 2] * r[i, 2]
    return out


def matmul3(a, b) -> np.ndarray:
    """Product of 3 x 3 matrices (or stacks (..., 3, 3) of them), summed in index order."""
    a = np.asarray(a, float)
    b = np.asarray(b, float)
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    for i in range(3):
        for j in range(3):
            out[..., i, j] = (a[..., i, 0] * b[..., 0, j] + a[..., i, 1] * b[..., 1, j]) + a[..., i, 2] * b[..., 2, j]
    return out


def matvec3(m, v) -> np.ndarray:
    """``m @ v`` for a 3 x 3 matrix and a 3-vector, summed in index order."""
    return rotate_rows(np.asarray(v, float), m)


def eigh3(a, sweeps: int = 50):
    """Eigenvalues (ascending) and eigenvectors (columns) of a symmetric 3 x 3 matrix.

    Cyclic Jacobi rotations in scalar IEEE arithmetic (Golub & Van Loan, *Matrix
    Computations*, 8.5), so the result has the same bits on every machine, where LAPACK's
    ``eigh`` depends on the BLAS kernel.  Each rotation takes ``t = sign(theta) /
    (|theta| + sqrt(theta^2 + 1))``, ``theta = (a_qq - a_pp) / (2 a_pq)``.
    """
    m = [[float(a[i][j]) for j in range(3)] for i in range(3)]
    v = [[1.0 if i == j else 0.0 for j in range(3)] for i in range(3)]
    for _ in range(sweeps):
        off = m[0][1] * m[0][1] + m[0][2] * m[0][2] + m[1][2] * m[1][2]
        scale = m[0][0] * m[0][0] + m[1][1] * m[1][1] + m[2][2] * m[2][2]
        if off <= 1e-36 * scale or off == 0.0:
            break
        for p, q in ((0, 1), (0, 2), (1, 2)):
            apq = m[p][q]
            if apq == 0.0:
                continue
            theta = (m[q][q] - m[p][p]) / (2.0 * apq)
            t = 1.0 / (abs(theta) + math.sqrt(theta * theta + 1.0))
            if theta < 0.0:
                t = -t
            c = 1.0 / math.sqrt(t * t + 1.0)
            s = t * c
            for k in range(3):   # m <- m J (columns p, q)
                mkp, mkq = m[k][p], m[k][q]
                m[k][p] = c * mkp - s * mkq
                m[k][q] = s * mkp + c * mkq
            for k in range(3):   # m <- J^T m (rows p, q)
                mpk, mqk = m[p][k], m[q][k]
                m[p][k] = c * mpk - s * mqk
                m[q][k] = s * mpk + c * mqk
            m[p][q] = m[q][p] = 0.0
            for k in range(3):
                vkp, vkq = v[k][p], v[k][q]
                v[k][p] = c * vkp - s * vkq
                v[k][q] = s * vkp + c * vkq
    order = sorted(range(3), key=lambda i: (m[i][i], i))
    w = np.array([m[i][i] for i in order])
    vec = np.array([[v[k][i] for i in order] for k in range(3)])
    return w, vec


def fsum_rows(a) -> np.ndarray:
    """Exactly rounded column sums of an array (n, k): the same whatever the summation order."""
    a = np.asarray(a, float)
    return np.array([math.fsum(a[:, j].tolist()) for j in range(a.shape[1])])
