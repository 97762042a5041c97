"""The engine's sphere-sphere loop works on blocks of touching contacts (gathered, then the
geometry and the contact law vectorised over the block, then added up in contact order).  Its
results must be *exactly* those of the plain loop that treats one contact after the other:
the same floating-point operations on every contact and the same order of the force sums.
The reference here is that plain loop, written out in Python with the engine's scalar contact
law; the comparison is bit for bit, over several blocks, two materials with and without rolling
friction, multi-sphere bodies (damping share) and one pair at zero distance.
"""

import math

import numpy as np
import pytest

from backends.numba_engine import forces as F
from backends.numba_engine import kernels as K


def _scene(seed):
    rng = np.random.default_rng(seed)
    n_side = 7
    r0 = 2.75e-3
    g = np.stack(np.meshgrid(*(np.arange(n_side),) * 3, indexing="ij"), -1).reshape(-1, 3)
    pos = g * 1.9 * r0 + rng.normal(0.0, 0.12 * r0, g.shape)  # most neighbours overlap a little
    n_s = pos.shape[0]
    pos[n_s - 1] = pos[n_s - 2]  # one pair at zero distance: skipped, flagged as overlap
    rad = rng.uniform(0.95, 1.05, n_s) * r0
    mat = rng.integers(0, 2, n_s).astype(np.int32)
    # bodies: the first 60 spheres form 20 three-sphere bodies, the rest are single spheres
    body = np.concatenate([np.repeat(np.arange(20), 3), 20 + np.arange(n_s - 60)]).astype(np.int32)
    n_b = int(body.max()) + 1
    b_pos = np.array([pos[body == b].mean(axis=0) for b in range(n_b)])
    b_vel = rng.normal(0.0, 0.05, (n_b, 3))
    b_w = rng.normal(0.0, 5.0, (n_b, 3))
    b_mass = rng.uniform(0.5, 2.0, n_b) * 1.7e-5
    # listed pairs: different bodies, gap below a skin, sorted by body pair
    skin = 0.3 * r0
    pairs = []
    for i in range(n_s):
        for j in range(i + 1, n_s):
            if body[i] != body[j] and np.linalg.norm(pos[i] - pos[j]) < rad[i] + rad[j] + skin:
                pairs.append((body[i] * n_b + body[j], i, j))
    pairs.sort()
    key = np.array([p[0] for p in pairs], np.int64)
    p_i = np.array([p[1] for p in pairs], np.int32)
    p_j = np.array([p[2] for p in pairs], np.int32)
    seg = np.flatnonzero(np.r_[True, key[1:] != key[:-1]])
    seg = np.r_[seg, key.size].astype(np.int64)
    # histories: nonzero on a third of the pairs (flag 1 there, as the engine keeps it)
    h = np.where(rng.random((key.size, 1)) < 0.33, rng.normal(0.0, 2e-6, (key.size, 3)), 0.0)
    flag = (np.abs(h).sum(axis=1) > 0).astype(np.uint8)
    e_star, g_star = K.effective_moduli(0.4, 2.8e6, 0.4, 2.8e6)
    tab = np.zeros((2, 2, 6))
    for mi in range(2):
        for mj in range(2):
            e = 0.3 + 0.1 * (mi + mj)
            tab[mi, mj] = (e_star, g_star, K.beta_from_restitution(e), 0.3 + 0.05 * (mi + mj),
                           0.05 if mi != mj else 0.0, math.sqrt(4 * g_star / e_star) if mi == mj else -1.0)
    return dict(p_i=p_i, p_j=p_j, key=key, seg=seg, h=h, flag=flag, pos=pos, rad=rad, mat=mat, body=body,
                b_pos=b_pos, b_vel=b_vel, b_w=b_w, b_mass=b_mass, tab=tab, n_b=n_b)


def _reference(d, mode, clamp, dt, maxov):
    """One contact at a time, in list order (the loop the blocks must reproduce)."""
    p_i, p_j, key, pos, rad, body = d["p_i"], d["p_j"], d["key"], d["pos"], d["rad"], d["body"]
    h = d["h"].copy()
    f = np.zeros((1, d["n_b"], 3)); t = np.zeros((1, d["n_b"], 3)); m = np.zeros((1, d["n_b"]))
    err = 0
    touching = []
    for k in range(key.size):
        i, j = p_i[k], p_j[k]
        dx, dy, dz = (float(pos[i, c] - pos[j, c]) for c in range(3))
        rs = float(rad[i] + rad[j])
        if dx * dx + dy * dy + dz * dz < rs * rs:
            touching.append(k)
        else:
            h[k] = 0.0
    u = 0
    while u < len(touching):
        v = u + 1
        while v < len(touching) and key[touching[v]] == key[touching[u]]:
            v += 1
        a, b = body[p_i[touching[u]]], body[p_j[touching[u]]]
        ma, mb = float(d["b_mass"][a]), float(d["b_mass"][b])
        m_star = ma * mb / (ma + mb) / (v - u)
        for k in touching[u:v]:
            i, j = p_i[k], p_j[k]
            dx, dy, dz = (float(pos[i, c] - pos[j, c]) for c in range(3))
            ri, rj = float(rad[i]), float(rad[j])
            rs = ri + rj
            dist = math.sqrt(dx * dx + dy * dy + dz * dz)
            delta = rs - dist
            if delta > maxov * min(ri, rj):
                err = 3
            if dist == 0.0:
                continue
            inv = 1.0 / dist
            nx, ny, nz = dx * inv, dy * inv, dz * inv
            fo = rj - 0.5 * delta
            cx, cy, cz = (float(pos[j, 0]) + fo * nx, float(pos[j, 1]) + fo * ny, float(pos[j, 2]) + fo * nz)
            aa = [c - float(d["b_pos"][a, q]) for q, c in enumerate((cx, cy, cz))]
            ba = [c - float(d["b_pos"][b, q]) for q, c in enumerate((cx, cy, cz))]
            wa = [float(x) for x in d["b_w"][a]]; wb = [float(x) for x in d["b_w"][b]]
            va = [float(x) for x in d["b_vel"][a]]; vb = [float(x) for x in d["b_vel"][b]]
            vx = (va[0] + wa[1] * aa[2] - wa[2] * aa[1]) - (vb[0] + wb[1] * ba[2] - wb[2] * ba[1])
            vy = (va[1] + wa[2] * aa[0] - wa[0] * aa[2]) - (vb[1] + wb[2] * ba[0] - wb[0] * ba[2])
            vz = (va[2] + wa[0] * aa[1] - wa[1] * aa[0]) - (vb[2] + wb[0] * ba[1] - wb[1] * ba[0])
            p = d["tab"][d["mat"][i], d["mat"][j]]
            fx, fy, fz, hx, hy, hz, fn = K.hertz_mindlin(delta, nx, ny, nz, vx, vy, vz, h[k, 0], h[k, 1], h[k, 2],
                                                         ri * rj / rs, m_star, p[0], p[1], p[2], p[3], dt,
                                                         clamp, p[5])
            h[k] = (hx, hy, hz)
            for c, fc in enumerate((fx, fy, fz)):
                f[0, a, c] += fc
                f[0, b, c] -= fc
            t[0, a] += (aa[1] * fz - aa[2] * fy, aa[2] * fx - aa[0] * fz, aa[0] * fy - aa[1] * fx)
            t[0, b] -= (ba[1] * fz - ba[2] * fy, ba[2] * fx - ba[0] * fz, ba[0] * fy - ba[1] * fx)
            if p[4] > 0.0 and fn > 0.0:
                m[0, a] += p[4] * fn * F._rolling_arm(aa[0], aa[1], aa[2], wa[0], wa[1], wa[2], mode)
                m[0, b] += p[4] * fn * F._rolling_arm(ba[0], ba[1], ba[2], wb[0], wb[1], wb[2], mode)
        u = v
    return f, t, m, h, err


@pytest.mark.parametrize("seed,mode,clamp", [(1, 0, False), (2, 1, True)])
def test_blocked_pair_loop_equals_one_contact_at_a_time(seed, mode, clamp):
    d = _scene(seed)
    dt, maxov = 2.5e-6, 0.2
    n_b = d["n_b"]
    buf_f = np.zeros((1, n_b, 3)); buf_t = np.zeros((1, n_b, 3)); buf_m = np.zeros((1, n_b))
    h = d["h"].copy()
    flag = d["flag"].copy()
    touch = np.empty(d["key"].size, np.int32)
    err = np.zeros(3, np.int64)
    near = np.arange(d["key"].size, dtype=np.int32)  # every listed pair visited
    F._pair_chunk(0, 0, d["seg"].size - 1, d["seg"], d["p_i"], d["p_j"], d["key"], h, touch, flag, near,
                  d["pos"], d["rad"], d["mat"], d["body"], d["b_pos"], d["b_vel"], d["b_w"], d["b_mass"],
                  d["tab"], np.array([mode, int(clamp), 0, 1, 0], np.int64),  # the edem preset's codes
                  np.array([dt, maxov]), buf_f, buf_t, buf_m, np.zeros((1, n_b, 3)), np.zeros((n_b, 3)), err)
    rf, rt, rm, rh, rerr = _reference(d, mode, clamp, dt, maxov)
    n_touch = int(flag.sum())
    assert n_touch > 2 * F.PAIR_BLOCK and n_touch % F.PAIR_BLOCK != 0  # several blocks, a partial last one
    assert np.any(rm != 0.0) and np.any(np.abs(rh).sum(axis=1) > 0)  # rolling friction and histories in play
    assert err[0] == rerr == 3  # the pair at zero distance
    for got, ref in ((buf_f, rf), (buf_t, rt), (buf_m, rm), (h, rh)):
        assert np.array_equal(got, ref), np.max(np.abs(got - ref))
