"""The numba-compiled loops behind :mod:`halfcar.sim.compiled` (import it, not this module).

Importing this module imports numba; the functions compile on first call, or load from
the on-disk cache (``cache=True``). Every array is float64 and C-contiguous.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True, nogil=True)
def linear_recursion(Phi, Ga, Gb, Gv, u, v, s0, starts, ck, ce, out):  # pragma: no cover
    """``out[b, k+1] = Phi s + Ga u[k] + Gb u[k+1] + Gv v[k] + sum of ce at step k``.

    Column-oriented (``nxt += column_j * s_j``) on transposed local copies of the step
    matrices: the inner loop runs over contiguous rows and vectorises."""
    nb, n, m = Ga.shape
    p = Gv.shape[2]
    N = out.shape[1]
    s = np.empty(n)
    nxt = np.empty(n)
    PhiT = np.empty((n, n))
    GaT = np.empty((m, n))
    GbT = np.empty((m, n))
    GvT = np.empty((p, n))
    for b in range(nb):
        for i in range(n):
            for j in range(n):
                PhiT[j, i] = Phi[b, i, j]
            for j in range(m):
                GaT[j, i] = Ga[b, i, j]
                GbT[j, i] = Gb[b, i, j]
            for j in range(p):
                GvT[j, i] = Gv[b, i, j]
        bu = b if u.shape[0] > 1 else 0
        bv = b if v.shape[0] > 1 else 0
        for i in range(n):
            s[i] = s0[b, i]
            out[b, 0, i] = s[i]
        c = starts[b]
        c_end = starts[b + 1]
        for k in range(N - 1):
            for i in range(n):
                nxt[i] = 0.0
            for j in range(n):
                sj = s[j]
                for i in range(n):
                    nxt[i] += PhiT[j, i] * sj
            for j in range(m):
                ua = u[bu, k, j]
                ub = u[bu, k + 1, j]
                for i in range(n):
                    nxt[i] += GaT[j, i] * ua + GbT[j, i] * ub
            for j in range(p):
                vj = v[bv, k, j]
                for i in range(n):
                    nxt[i] += GvT[j, i] * vj
            while c < c_end and ck[c] == k:
                for i in range(n):
                    nxt[i] += ce[c, i]
                c += 1
            for i in range(n):
                s[i] = nxt[i]
                out[b, k + 1, i] = nxt[i]


@njit(cache=True, nogil=True)
def _force(b, s, ub, P, flags, smap, gen, f):  # pragma: no cover
    """Generalised force ``f`` (4) of the compiled laws at state ``s`` (8), road ``ub``."""
    F0 = 0.0
    F1 = 0.0
    if flags[0] or flags[1] or flags[2]:
        d0 = 0.0
        d1 = 0.0
        v0 = 0.0
        v1 = 0.0
        for i in range(4):
            d0 += s[i] * smap[b, i, 0]
            d1 += s[i] * smap[b, i, 1]
            v0 += s[4 + i] * smap[b, i, 0]
            v1 += s[4 + i] * smap[b, i, 1]
        if flags[0]:  # damper asymmetry: -a b |v|
            F0 += P[b, 0] * abs(v0)
            F1 += P[b, 1] * abs(v1)
        if flags[1]:  # Coulomb friction: F_c tanh(v / v_eps)
            F0 += P[b, 2] * math.tanh(v0 * P[b, 4])
            F1 += P[b, 3] * math.tanh(v1 * P[b, 4])
        if flags[2]:  # cubic spring
            F0 += P[b, 5] * (d0 * d0 * d0)
            F1 += P[b, 6] * (d1 * d1 * d1)
        if flags[3]:  # bump stop
            F0 += P[b, 7] * max(0.0, d0 - P[b, 8])
            F1 += P[b, 7] * max(0.0, d1 - P[b, 8])
    for i in range(4):
        f[i] = F0 * gen[b, 0, i] + F1 * gen[b, 1, i]
    if flags[4]:  # wheel lift-off: the tyre never pulls
        f[0] += max(P[b, 9] * (ub[0] - s[0]) - P[b, 11], 0.0)
        f[1] += max(P[b, 10] * (ub[1] - s[1]) - P[b, 12], 0.0)


@njit(cache=True, nogil=True)
def pec_loop(s0, M, wc, WbH, u, P, flags, smap, gen, SF):  # pragma: no cover
    """Exponential-Euler predictor, exponential-trapezoid corrector, one force a step."""
    nb, K, n = wc.shape
    x = np.empty(n + 4)
    r = np.empty(2 * n)
    f = np.empty(4)
    for b in range(nb):
        bu = b if u.shape[0] > 1 else 0
        for i in range(n):
            x[i] = s0[b, i]
        _force(b, x[:n], u[bu, 0], P, flags, smap, gen, f)
        for i in range(4):
            x[n + i] = f[i]
        for i in range(n + 4):
            SF[b, 0, i] = x[i]
        for k in range(K):
            for j in range(2 * n):
                acc = 0.0
                for i in range(n + 4):
                    acc += x[i] * M[b, i, j]
                r[j] = acc + wc[b, k, j % n]
            _force(b, r[:n], u[bu, k + 1], P, flags, smap, gen, f)
            for j in range(n):
                acc = 0.0
                for i in range(4):
                    acc += f[i] * WbH[b, i, j]
                x[j] = acc + r[n + j]
            for i in range(4):
                x[n + i] = f[i]
            for i in range(n + 4):
                SF[b, k + 1, i] = x[i]


def warm_up() -> None:
    """Call each kernel once on tiny inputs (compiles, or loads the cache)."""
    n, m = 8, 2
    eye = np.eye(n)[None]
    out = np.empty((1, 3, n))
    linear_recursion(eye, np.zeros((1, n, m)), np.zeros((1, n, m)), np.zeros((1, n, 0)),
                     np.zeros((1, 3, m)), np.zeros((1, 2, 0)), np.zeros((1, n)),
                     np.zeros(2, dtype=np.int64), np.zeros(0, dtype=np.int64),
                     np.zeros((0, n)), out)
    pec_loop(np.zeros((1, n)), np.zeros((1, n + 4, 2 * n)), np.zeros((1, 2, n)),
             np.zeros((1, 4, n)), np.zeros((1, 3, 2)), np.zeros((1, 13)),
             np.zeros(5, dtype=np.bool_), np.zeros((1, 4, 2)), np.zeros((1, 2, 4)),
             np.empty((1, 3, n + 4)))


@njit(cache=True, nogil=True)
def poly_track(breaks, coeffs, x, u, D, comb, fact):  # pragma: no cover
    """One tyre's track over a piecewise-polynomial road (``solver._poly_track``'s numbers).

    ``coeffs`` ``(pieces, D + 1)`` (padded), piece ``i`` about ``breaks[i - 1]`` (piece 0
    about ``breaks[0]``); ``u`` the road's heights at ``x``; ``comb[i, j] = C(i, j)``,
    ``fact[j] = j!``. Returns ``q, special, mis, kink_step, tau, dcoef``, one pass over the
    samples instead of ~40 numpy calls. Powers are ``pow`` with float exponents, as numpy's
    ``**`` on arrays (an integer power would be repeated products: other last bits)."""
    N = x.size
    nq = max(D - 1, 0)
    ncoef = coeffs.shape[1]
    q = np.zeros((N - 1, nq))
    idx = np.searchsorted(breaks, x, side="right")
    nspecial = 0
    for k in range(N - 1):
        if idx[k + 1] != idx[k]:
            nspecial += 1
    special = np.empty(nspecial, dtype=np.int64)
    mis = np.empty(nspecial)
    c = 0
    for k in range(N - 1):
        i = idx[k]
        dxk = x[k + 1] - x[k]
        org = breaks[0] if i == 0 else breaks[i - 1]
        if D >= 2:
            curved = False
            for jj in range(2, ncoef):
                if coeffs[i, jj] != 0.0:
                    curved = True
            if curved:
                y = x[k] - org
                for j in range(2, D + 1):
                    a = coeffs[i, D] * comb[D, j]
                    for ii in range(D - 1, j - 1, -1):  # Horner in y
                        a = a * y + coeffs[i, ii] * comb[ii, j]
                    q[k, j - 2] = a * dxk ** float(j)
        if idx[k + 1] != i:  # the end sample is in another piece
            delta = x[k] - org
            tot = 0.0
            for j in range(D + 1):
                aj = 0.0
                for ii in range(j, D + 1):
                    aj += coeffs[i, ii] * (comb[ii, j] * delta ** float(ii - j))
                tot += aj * dxk ** float(j)
            special[c] = k
            mis[c] = u[k + 1] - tot
            c += 1
    nk = 0
    for b in range(breaks.size):
        if breaks[b] > x[0] and breaks[b] <= x[N - 1]:
            nk += 1
    kink = np.empty(nk, dtype=np.int64)
    tau = np.empty(nk)
    dcoef = np.empty((nk, D + 1))
    c = 0
    for b in range(breaks.size):
        if not (breaks[b] > x[0] and breaks[b] <= x[N - 1]):
            continue
        k = np.searchsorted(x, breaks[b], side="left") - 1
        dxk = x[k + 1] - x[k]
        tau[c] = min(max((x[k + 1] - breaks[b]) / dxk, 0.0), 1.0)
        org = breaks[0] if b == 0 else breaks[b - 1]
        delta = breaks[b] - org
        for j in range(D + 1):
            aj = 0.0
            for ii in range(j, D + 1):
                aj += coeffs[b, ii] * (comb[ii, j] * delta ** float(ii - j))
            dcoef[c, j] = (coeffs[b + 1, j] - aj) * fact[j] * dxk ** float(j)
        kink[c] = k
        c += 1
    return q, special, mis, kink, tau, dcoef
