"""Exact discrete-time simulation of the linear half-car model, batched.

Two discretisations of the road input, both exact for the input they assume:

* **Piecewise-polynomial roads** (the paper's bump, steps, ramps, humps, cushions,
  potholes; :class:`halfcar.roads.profiles.PiecewisePolynomialRoad`), the default for them. At
  constant speed each tyre sees a polynomial of time between kinks; over a step
  ``u(t_k + s h) = u[k](1 - s) + u[k+1] s + sum_j q_j (s^j - s)`` and::

      s[k+1] = Phi s[k] + Ga u[k] + Gb u[k+1] + Gq q[k]

  from one matrix exponential of the state with the input chain ``u, u', ..., u^(D)``
  appended (:func:`discretize_poly`). A step holding a kink of either tyre (front and
  rear meet each kink at different times) gets a sparse correction: the response to
  the jump in the polynomial from the kink to the step's end (:func:`_kink_responses`).
  The result is the exact solution sampled at the output rate, to rounding (~1e-12 of
  each state's peak on the paper's bump at 1 kHz), with no oversampling.
* **Sampled roads** (ISO 8608, sines, measured profiles): the road is held linear
  between samples (first-order hold, :func:`discretize_foh`), optionally on a grid
  ``oversample`` times finer, folded into the output step so that only output-rate
  arrays exist (:func:`_oversampled_operators`). The hold's error falls as ``h^2``; on
  the paper's bump at 1 kHz it would be 1e-5 of the peak pitch and 1e-3 of the peak
  wheel velocity (the bump's slope jumps at its edges).

The recursion is lifted to blocks of ``L`` steps (:func:`_run_lifted`): every state of
every vehicle is one batched matrix product of the block's inputs and its start state,
and the block starts follow from a prefix scan (:func:`_scan_starts`, ``log2`` of the
block count in products). There is no Python loop over time. :func:`_run_loop` is the
plain step-by-step reference.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import threading
from collections import OrderedDict

import numpy as np
import scipy.linalg

from halfcar.common import budget
from halfcar.common.blas import _single_threaded_blas
from halfcar.roads.profiles import (
    PiecewisePolynomialRoad,
    Road,
    _shift_poly,
    constant_speed_positions,
    wheel_inputs,
)
from halfcar.sim import compiled
from halfcar.sim.response import Response
from halfcar.vehicle.model import N_STATE, state_space
from halfcar.vehicle.params import VehicleParams

#: Speed (m/s) at which the Table 3 SUV reproduces the paper's 4.2628 m/s^2 peak
#: acceleration over its bump (4.57 km/h; the paper does not state its speed).
DEFAULT_SPEED = 4.57 / 3.6
#: Default time before the front tyre meets the first road feature (s).
LEAD_TIME = 0.5
#: Default time simulated after the rear tyre leaves the last feature (s): the record length
#: of a default simulation and of the DOE runs (not a settle time: see model.settle_time).
TAIL_TIME = 3.0
def discretize_foh(A: np.ndarray, B: np.ndarray, h: float):
    """First-order-hold discretisation of a batch: returns ``Phi, G1, G2``.

    ``A`` is ``(nb, n, n)``, ``B`` is ``(nb, n, m)``.
    """
    nb, n, _ = A.shape
    m = B.shape[2]
    big = np.zeros((nb, n + 2 * m, n + 2 * m))
    big[:, :n, :n] = A * h
    big[:, :n, n:n + m] = B * h
    big[:, n:n + m, n + m:] = np.eye(m)
    E = scipy.linalg.expm(big)
    return E[:, :n, :n], E[:, :n, n:n + m], E[:, :n, n + m:]


def _forcing(G1, G2, u):
    """Per-step input term ``w[k] = G1 u[k] + G2 (u[k+1] - u[k])``, shape ``(nb, N-1, n)``.

    ``u`` is ``(N, m)`` when every vehicle sees the same road, else ``(nb, N, m)``.
    """
    nb, n, m = G1.shape
    if u.ndim == 2:
        # One BLAS product for the whole batch sharing the road.
        pair = np.concatenate([u[:-1], u[1:]], axis=1)  # (N-1, 2m)
        G = np.concatenate([G1 - G2, G2], axis=2)  # (nb, n, 2m)
        w = pair @ G.reshape(nb * n, 2 * m).T
        return np.ascontiguousarray(w.reshape(-1, nb, n).transpose(1, 0, 2))
    return u[:, :-1] @ np.swapaxes(G1 - G2, 1, 2) + u[:, 1:] @ np.swapaxes(G2, 1, 2)


def _run_loop(Phi, w, s0):
    """Reference recursion ``s[k+1] = Phi s[k] + w[k]``, one batched product per step."""
    nb, steps, n = w.shape
    # Time-major buffers keep each step's reads and writes contiguous.
    wt = np.ascontiguousarray(w.transpose(1, 0, 2))[..., None]
    out = np.empty((steps + 1, nb, n, 1))
    out[0, :, :, 0] = s0
    for k in range(steps):
        np.matmul(Phi, out[k], out=out[k + 1])
        out[k + 1] += wt[k]
    return out[..., 0].transpose(1, 0, 2)


def _block_operators(Phi, Ga, Gb, L, Gv=None):
    """Lifted form of ``L`` steps of ``s[k+1] = Phi s[k] + Ga u[k] + Gb u[k+1] + Gv v[k]``.

    Returns
    -------
    W : (nb, K, L*n) -- ``[u[0..L], v[0..L-1]] @ W`` flattens the input part of
        ``s[0..L-1]``; ``K = (L+1) m + L p`` (``u[L]`` has a zero row).
    W_s : (nb, n, L*n) -- ``s[0] @ W_s`` is the free part of ``s[0..L-1]``.
    W_end : (nb, K, n) -- ``[u, v] @ W_end`` is ``s[L]`` from ``s[0] = 0``.
    pw : (nb, L+1, n, n) -- ``Phi^0 .. Phi^L``.
    """
    nb, n, m = Ga.shape
    pw = np.empty((nb, L + 1, n, n))  # Phi^0 .. Phi^L
    pw[:, 0] = np.eye(n)
    for p in range(L):
        pw[:, p + 1] = Phi @ pw[:, p]
    PGa, PGb = pw[:, :L] @ Ga[:, None], pw[:, :L] @ Gb[:, None]  # (nb, L, n, m)
    # After q steps, sample u[k] (1 <= k <= q) enters through H[q-k], with H[0] = Gb and
    # H[d] = Phi^(d-1) Ga + Phi^d Gb; u[0] only through Phi^(q-1) Ga. Zero for k > q.
    H = np.zeros((nb, 2 * L + 1, n, m))
    H[:, L] = Gb
    H[:, L + 1:] = PGa + np.concatenate([PGb[:, 1:], pw[:, L:] @ Gb[:, None]], axis=1)
    q, k = np.arange(L + 1)[:, None], np.arange(L + 1)[None, :]
    C = H[:, L + q - k]  # (nb, q, k, n, m)
    C[:, 0, 0] = 0.0
    C[:, 1:, 0] = PGa
    W_in = C[:, :L].transpose(0, 2, 4, 1, 3).reshape(nb, (L + 1) * m, L * n)
    W_end = C[:, L].transpose(0, 1, 3, 2).reshape(nb, (L + 1) * m, n)
    if Gv is not None:
        pv = Gv.shape[2]
        # v[j] reaches s[q] (q > j) through Phi^(q-1-j) Gv.
        Hv = np.zeros((nb, 2 * L + 1, n, pv))
        Hv[:, L:2 * L] = pw[:, :L] @ Gv[:, None]
        j = np.arange(L)[None, :]
        Cv = Hv[:, L + q - 1 - j]  # (nb, q in 0..L, j, n, pv)
        W_in = np.concatenate(
            [W_in, Cv[:, :L].transpose(0, 2, 4, 1, 3).reshape(nb, L * pv, L * n)], axis=1)
        W_end = np.concatenate(
            [W_end, Cv[:, L].transpose(0, 1, 3, 2).reshape(nb, L * pv, n)], axis=1)
    W_s = pw[:, :L].transpose(0, 3, 1, 2).reshape(nb, n, L * n)
    return W_in, W_s, W_end, pw


def choose_block(nb: int, steps: int, p: int = 0) -> int:
    """Steps per block of the lifted recursion for ``nb`` vehicles, ``steps`` steps and
    ``p`` extra inputs per step.

    The lifted product costs ``~2 n ((L+1) m + L p + n)`` flops per step and grows with
    ``L``; the prefix scan over the block starts costs ``~2 n^2 log2(steps / L) / L`` and
    falls with it. With no Python loop left, the call count hardly depends on ``L``.
    Measured CPU time on the 2-core machine (3 s at 1 kHz, the paper's bump; medians):
    1 run 2.3 ms for every ``L`` in 4..24 (fixed costs dominate); 81 runs 39 ms at
    ``L = 8`` against 42-59 ms at 4, 12, 16, 24; 729 runs 264 ms at 8 against 286 at 12
    and 535 at 4. More inputs per step (an oversampled hold) favour shorter blocks.
    """
    L = 8 if p <= 4 else 4
    return max(1, min(L, steps))


def _scan_starts(Phi_L, f_end, s0):
    """Block-start states ``S[0] = s0``, ``S[j+1] = Phi_L S[j] + f_end[j]`` by doubling.

    A Hillis-Steele prefix scan: ``ceil(log2(nblk))`` batched products instead of a
    Python loop over the blocks. Returns ``(nb, nblk, n)``.
    """
    nb, nblk, n = f_end.shape[0], f_end.shape[1] + 1, s0.shape[1]
    S = np.empty((nb, nblk, n))
    S[:, 0] = s0
    S[:, 1:] = f_end
    PT = np.swapaxes(Phi_L, 1, 2)
    d = 1
    while d < nblk:
        S[:, d:] += S[:, :-d] @ PT
        d *= 2
        if d < nblk:
            PT = PT @ PT
    return S


def _run_lifted(Phi, Ga, Gb, u, s0, Gv=None, v=None, corrections=None, block=None):
    """``s[k+1] = Phi s[k] + Ga u[k] + Gb u[k+1] + Gv v[k] (+ e[k])`` for all ``k``, lifted.

    Parameters
    ----------
    Phi, Ga, Gb, Gv : (nb, n, n), (nb, n, m), (nb, n, m), (nb, n, p) step matrices.
    u : (N, m) shared by the batch, or (nb, N, m): samples at the step ends.
    v : (N-1, p) or (nb, N-1, p): extra per-step inputs (polynomial coefficients,
        interior samples of an oversampled road), or None.
    corrections : ``(b, k, e)``, sparse extra forcing ``e`` ``(K, n)`` of vehicle ``b[i]``
        over step ``k[i]`` (the kinks of a piecewise-polynomial road), or None.
    s0 : (nb, n) initial states.

    Inside a block of ``L`` steps every state is ``Phi^i`` times the block's start plus a
    fixed linear map of the block's inputs (:func:`_block_operators`); the block starts
    follow by a prefix scan (:func:`_scan_starts`). So the whole run is a handful of
    batched matrix products, with no Python loop over time. Exact up to rounding: the
    same recursion, only regrouped. Returns ``(nb, N, n)``.
    """
    nb, n, m = Ga.shape
    N = u.shape[-2]
    steps = N - 1
    if block is None and nb <= compiled.LINEAR_MAX_BATCH and compiled.linear_enabled():
        # small batches: the plain recursion compiled (the lifted form's cost there is a
        # fixed count of numpy calls, not arithmetic), when asked for
        return compiled.linear_recursion(Phi, Ga, Gb, u, s0, Gv, v, corrections)
    pv = 0 if v is None else v.shape[-1]
    L = choose_block(nb, steps, pv) if block is None else max(1, min(int(block), steps))
    nblk = -(-N // L)  # blocks cover the N states s[0..N-1]
    pad = nblk * L + 1 - N
    shared = u.ndim == 2 and (v is None or v.ndim == 2)
    if u.ndim == 2 and not shared:
        u = np.broadcast_to(u, (nb,) + u.shape)
    if v is not None and v.ndim == 2 and not shared:
        v = np.broadcast_to(v, (nb,) + v.shape)
    # Hold the last sample over the padding (and no extra input); cut off below.
    if pad:
        u = np.concatenate([u, np.repeat(u[..., -1:, :], pad, axis=-2)], axis=-2)
        if v is not None:
            v = np.concatenate([v, np.zeros(v.shape[:-2] + (pad, pv))], axis=-2)
    W, W_s, W_end, pw = _block_operators(Phi, Ga, Gb, L, Gv if v is not None else None)
    win = u[..., np.arange(nblk)[:, None] * L + np.arange(L + 1), :]  # (.., nblk, L+1, m)
    win = win.reshape(win.shape[:-2] + ((L + 1) * m,))
    if v is not None:
        win = np.concatenate([win, v.reshape(v.shape[:-2] + (nblk, L * pv))], axis=-1)
    K = win.shape[-1]
    if shared:  # one BLAS product for the whole batch
        f_end = (win @ W_end.transpose(1, 0, 2).reshape(K, nb * n)).reshape(nblk, nb, n)
        f_end = f_end.transpose(1, 0, 2)
    else:
        f_end = win @ W_end  # (nb, nblk, n)
    f_end = np.ascontiguousarray(f_end[:, :-1])
    if corrections is not None:
        b, k, e = corrections
        j, i0 = np.divmod(k, L)
        end = j < nblk - 1  # the last block's end is past the run
        # A correction over step k enters s[k+1] unchanged and the block end through
        # Phi^(L-1-i0).
        np.add.at(f_end, (b[end], j[end]),
                  (pw[b[end], L - 1 - i0[end]] @ e[end][..., None])[..., 0])
    S = _scan_starts(pw[:, L], f_end, s0)
    if shared:
        # One batched product of [inputs, block start] per vehicle: the output is written
        # once, in its final layout.
        Z = np.concatenate([np.broadcast_to(win, (nb,) + win.shape), S], axis=2)
        out = Z @ np.concatenate([W, W_s], axis=1)
    else:
        out = S @ W_s
        out += win @ W
    out = out.reshape(nb, nblk * L, n)
    if corrections is not None:
        # ... and the states after it inside its own block through Phi^(i - i0 - 1).
        o = np.arange(1, L)
        pair, oo = np.nonzero(i0[:, None] + o[None, :] < L)
        oo = o[oo]
        bs = b[pair]
        np.add.at(out, (bs, k[pair] + oo), (pw[bs, oo - 1] @ e[pair][..., None])[..., 0])
    return out[:, :N]


def _run_blocked(Phi, G1, G2, u, s0, block=None):
    """The FOH recursion of :func:`_run_loop` (inputs ``u`` sampled), lifted
    (:func:`_run_lifted`); ``block`` steps per block (default :func:`choose_block`)."""
    return _run_lifted(Phi, G1 - G2, G2, u, s0, block=block)


def simulate_inputs(
    params: VehicleParams,
    t: np.ndarray,
    u: np.ndarray,
    *,
    s0: np.ndarray | None = None,
    method: str = "blocked",
) -> np.ndarray:
    """States for given road inputs on a uniform time grid.

    Parameters
    ----------
    params : vehicle or batch of vehicles (B).
    t : (N,) uniform times (s).
    u : (N, 2) or (B, N, 2) road height under front and rear tyre (m).
    s0 : (8,) or (B, 8) initial state about equilibrium; zero by default.
    method : ``"blocked"`` (fast, :func:`_run_blocked`) or ``"loop"`` (the plain
        step-by-step reference, :func:`_run_loop`); both give the same states to rounding.

    Returns
    -------
    (B, N, 8) states.
    """
    t = np.asarray(t, dtype=float)
    if t.ndim != 1 or t.size < 2:
        raise ValueError("t must be a 1-D array of at least two times")
    dt = np.diff(t)
    h = float(dt.mean())
    if not np.allclose(dt, h, rtol=1e-9, atol=0):
        raise ValueError("simulate_inputs needs a uniform time grid")
    if method not in ("blocked", "loop"):
        raise ValueError(f"method must be 'blocked' or 'loop'; got {method!r}")
    nb = params.batch_size or 1
    u = np.asarray(u, dtype=float)
    if u.ndim == 3 and u.shape[0] == 1:
        u = u[0]
    if u.shape not in ((t.size, 2), (nb, t.size, 2)):
        raise ValueError(f"u must have shape (N, 2) or (B, N, 2) = ({nb}, {t.size}, 2); "
                         f"got {u.shape}")
    if not np.all(np.isfinite(u)):
        raise ValueError("road input u contains NaN or inf")
    s0 = np.zeros((nb, N_STATE)) if s0 is None else np.broadcast_to(
        np.asarray(s0, dtype=float), (nb, N_STATE)).copy()
    with _single_threaded_blas():
        Phi, G1, G2 = discretize_foh(*state_space(params), h)
        if method == "blocked":
            return _run_blocked(Phi, G1, G2, u, s0)
        return _run_loop(Phi, _forcing(G1, G2, u), s0)


def discretize_poly(A: np.ndarray, B: np.ndarray, h: float, degree: int):
    """Exact discretisation for inputs polynomial in time over each step.

    Over a step of ``h`` with ``u(t_k + s h) = u[k] (1 - s) + u[k+1] s +
    sum_{j=2}^{D} q_j (s^j - s)`` (any polynomial of degree ``D`` in ``s``, written by
    its end samples and ``D - 1`` coefficients per input)::

        s[k+1] = Phi s[k] + Ga u[k] + Gb u[k+1] + Gq q[k]

    exactly. Returns ``Phi, Ga, Gb, Gq`` with ``Gq`` ``(nb, n, m (D-1))``, its columns
    ordered ``(j - 2) m + input``. All come from one exponential of the input chain
    ``u -> u' -> ... -> u^(D)`` appended to the state (Van Loan's method); ``D = 1`` is
    the first-order hold (:func:`discretize_foh`).
    """
    nb, n, _ = A.shape
    m = B.shape[2]
    D = max(1, int(degree))
    size = n + m * (D + 1)
    big = np.zeros((nb, size, size))
    big[:, :n, :n] = A * h
    big[:, :n, n:n + m] = B * h
    for i in range(D):
        a = n + i * m
        big[:, a:a + m, a + m:a + 2 * m] = np.eye(m)
    E = scipy.linalg.expm(big)
    # Response to s^j: j! times the block fed by the chain's j-th derivative.
    R = [math.factorial(j) * E[:, :n, n + j * m:n + (j + 1) * m] for j in range(D + 1)]
    Gq = (np.concatenate([R[j] - R[1] for j in range(2, D + 1)], axis=2) if D >= 2
          else np.zeros((nb, n, 0)))
    return E[:, :n, :n], R[0] - R[1], R[1], Gq


@functools.lru_cache(maxsize=8)
def _inv_factorials(k: int) -> np.ndarray:
    """``1 / j!`` for ``j = 0 .. k``."""
    return np.array([1.0 / math.factorial(j) for j in range(k + 1)])


def _kink_series(A, B, h):
    """``(scale, P)`` of :func:`_kink_responses`: the scaled series terms ``X^k B h``
    ``(nb, terms, n, m)``, or ``P = None`` when the step is too stiff for the series."""
    nb, n, m = B.shape
    scale = np.ones(n)
    scale[n // 2:] = h
    X = A * h * scale[:, None] / scale[None, :]
    Bh = B * h * scale[:, None]
    r = float(np.max(np.sum(np.abs(X), axis=1)))
    if r > 3.0:
        return scale, None
    terms = 8
    while r**terms / math.factorial(terms) > 1e-18 * math.exp(-r) and terms < 60:
        terms += 1
    P = np.empty((nb, terms, n, m))
    P[:, 0] = Bh
    for k in range(1, terms):
        P[:, k] = X @ P[:, k - 1]
    return scale, P


def _kink_responses(A, B, h, b, col, tau, dcoef, series=None):
    """Zero-state response at ``tau`` (in steps) to ``sum_j dcoef_j s^j / j!`` in input ``col``.

    For a batch of kinks: vehicle ``b``, input column ``col``, remaining time ``tau`` in
    ``[0, 1]`` of the step after the kink, ``dcoef`` ``(K, D+1)`` the jump's derivatives
    (per step^j). The series ``sum_k (A h)^k B h tau^(k+j+1) / (k+j+1)!`` is summed in
    coordinates where the velocities are scaled by ``h`` (so the step matrix has a norm
    near one and the series converges in ~20 terms without cancellation); a stiffer step
    falls back to one matrix exponential per kink. ``series``: :func:`_kink_series` of
    ``A, B, h``, when the caller has it (:func:`_exact_operators`).
    """
    nb, n, m = B.shape
    K, D1 = dcoef.shape
    if K == 0:
        return np.zeros((0, n))
    scale, P = _kink_series(A, B, h) if series is None else series
    if P is not None:
        terms = P.shape[1]
        kk = np.arange(terms)[None, :, None] + np.arange(D1)[None, None, :] + 1
        wts = np.sum(dcoef[:, None, :] * tau[:, None, None] ** kk * _inv_factorials(kk.max())[kk],
                     axis=2)  # (K, terms)
        resp = np.einsum("kt,ktn->kn", wts, P[b, :, :, col])
        return resp / scale
    size = n + D1
    big = np.zeros((K, size, size))
    big[:, :n, :n] = A[b] * h
    big[:, :n, n] = B[b, :, col] * h
    for i in range(D1 - 1):
        big[:, n + i, n + i + 1] = 1.0
    E = scipy.linalg.expm(big * tau[:, None, None])
    return np.einsum("kj,knj->kn", dcoef, E[:, :n, n:])


def _poly_track(road: PiecewisePolynomialRoad, x: np.ndarray, D: int):
    """What one tyre sees of a piecewise-polynomial road at positions ``x`` (uniform steps).

    Returns ``u`` (N,) the height at each sample; ``q`` (N-1, D-1) the per-step
    polynomial coefficients of :func:`discretize_poly` (of the piece each step starts
    in); ``(k, tau, dcoef)`` the kinks, by step, remaining fraction of the step and the
    jump's derivatives; ``(k_mis, mis)`` the steps whose end sample differs from the
    start piece's value there (by ``mis``).
    """
    breaks, coeffs = road._cached_pieces()
    if coeffs.shape[1] < D + 1:
        coeffs = np.pad(coeffs, ((0, 0), (0, D + 1 - coeffs.shape[1])))
    origin = np.concatenate([breaks[:1], breaks])
    idx = np.searchsorted(breaks, x, side="right")
    # The samples are the road's own heights (what wheel_inputs reports).
    u = road(x)
    dx = np.diff(x)
    q = np.zeros((x.size - 1, max(D - 1, 0)))
    if D >= 2:
        # Taylor coefficients of order >= 2 at each step's start, only where the piece
        # has them (a_j = sum_{i>=j} C(i, j) c_i y^(i-j)), times dx^j.
        curved = np.nonzero(np.any(coeffs[idx[:-1], 2:] != 0, axis=1))[0]
        if curved.size:
            i = idx[curved]
            y = x[curved] - origin[i]
            c = coeffs[i]
            for j in range(2, D + 1):
                a = c[:, D] * math.comb(D, j)
                for ii in range(D - 1, j - 1, -1):  # Horner in y
                    a = a * y + c[:, ii] * math.comb(ii, j)
                q[curved, j - 2] = a * dx[curved] ** j
    special = np.nonzero(idx[1:] != idx[:-1])[0]
    i = idx[special]
    a = _shift_poly(coeffs[i], x[special] - origin[i])
    mis = u[special + 1] - np.sum(a * dx[special, None] ** np.arange(D + 1), axis=1)
    inside = (breaks > x[0]) & (breaks <= x[-1])
    bi = np.nonzero(inside)[0]
    k = np.searchsorted(x, breaks[bi], side="left") - 1
    tau = (x[k + 1] - breaks[bi]) / dx[k]
    delta = coeffs[bi + 1] - _shift_poly(coeffs[bi], breaks[bi] - origin[bi])
    fact = np.array([math.factorial(j) for j in range(D + 1)], dtype=float)
    dcoef = delta * fact * dx[k][:, None] ** np.arange(D + 1)
    return u, q, (k, np.clip(tau, 0.0, 1.0), dcoef), (special, mis)


class _OperatorCache:
    """The exact path's operators of a vehicle batch, kept by its parameter values, ``h``
    and the road's degree: ``A, B`` (:func:`state_space`), ``Phi, Ga, Gb, Gq``
    (:func:`discretize_poly`) and the kink series (:func:`_kink_series`).

    They are a third of a single 3 s run at 1 kHz (state space 0.15 ms, the 14 x 14
    exponential 0.23 ms, the series ~0.1 ms of ~1.4 ms CPU), and a fit, a DOE's
    confirmation or a speed scan asks for the same vehicle again. The same arithmetic
    either way, so the same bits. Bounded in bytes (least recently used dropped first);
    the arrays handed out are read-only.
    """

    def __init__(self, max_mb: float = 32.0):
        self.max_bytes = int(max_mb * 2**20)
        self._items: OrderedDict = OrderedDict()
        self._bytes = 0
        self._lock = threading.Lock()

    @staticmethod
    def key(params: VehicleParams, h: float, degree: int):
        """Parameter values (a float, or the bytes of a batch's array, per field), batch
        size, step and degree."""
        vals = tuple(v if isinstance(v, float) else np.asarray(v, dtype=float).tobytes()
                     for v in (getattr(params, f.name) for f in dataclasses.fields(params)))
        return (vals, params.batch_size, float(h), int(degree))

    def get(self, params: VehicleParams, h: float, degree: int):
        """``(A, B, (Phi, Ga, Gb, Gq), series)``, computed once per key."""
        key = self.key(params, h, degree)
        with self._lock:
            hit = self._items.get(key)
            if hit is not None:
                self._items.move_to_end(key)
                return hit[0]
        A, B = state_space(params)
        ops = discretize_poly(A, B, h, degree)
        series = _kink_series(A, B, h)
        arrays = [A, B, *ops, *(a for a in series if a is not None)]
        for a in arrays:
            a.flags.writeable = False
        value = (A, B, ops, series)
        size = sum(a.nbytes for a in arrays)
        if size <= self.max_bytes // 4:
            with self._lock:
                if key not in self._items:
                    self._items[key] = (value, size)
                    self._bytes += size
                while self._bytes > self.max_bytes:
                    _, (_, sz) = self._items.popitem(last=False)
                    self._bytes -= sz
        return value

    def clear(self):
        """Forget every kept operator."""
        with self._lock:
            self._items.clear()
            self._bytes = 0


#: The process's cache of exact-path operators (:class:`_OperatorCache`).
_EXACT_OPERATORS = _OperatorCache()


def _simulate_exact(A, B, road, x_front, wheelbases, h, s0=None, operators=None):
    """States over a piecewise-polynomial road at constant speed, exact to rounding.

    ``A, B`` the batch's ``(nb, 8, 8)``, ``(nb, 8, 2)``; ``x_front`` (N,) front-tyre
    positions on a uniform time grid, or (nb, N), one track per vehicle (own speed or
    start); ``wheelbases`` (nb,). ``operators``: ``((Phi, Ga, Gb, Gq), series)`` of
    ``A, B, h`` and the road's degree when the caller has them (:data:`_EXACT_OPERATORS`).
    Returns ``(states (nb, N, 8), u (N, 2) or (nb, N, 2))``.
    """
    nb = A.shape[0]
    D = max(1, road.degree)
    if operators is None:
        Phi, Ga, Gb, Gq = discretize_poly(A, B, h, D)
        series = None
    else:
        (Phi, Ga, Gb, Gq), series = operators
    x_front = np.asarray(x_front, dtype=float)
    N = x_front.shape[-1]
    everyone = np.arange(nb)
    # Tracks: (positions, input column, the vehicles that see them).
    if x_front.ndim == 1:
        tracks = [(x_front, 0, everyone)]
        tracks += [(x_front - L, 1, np.nonzero(wheelbases == L)[0]) for L in np.unique(wheelbases)]
    else:
        tracks = [(x_front[b], 0, np.array([b])) for b in range(nb)]
        tracks += [(x_front[b] - wheelbases[b], 1, np.array([b])) for b in range(nb)]
    # compiled where the compiled recursion is asked for (the same numbers, tested)
    track = compiled.poly_track if compiled.linear_enabled() else _poly_track
    seen = [(track(road, x, D), col, sel) for x, col, sel in tracks]
    nq = max(D - 1, 0)
    if len(seen) == 2:  # the whole batch shares one road input
        u = np.stack([seen[0][0][0], seen[1][0][0]], axis=1)
        q = np.stack([seen[0][0][1], seen[1][0][1]], axis=2).reshape(N - 1, -1)
    else:
        u = np.empty((nb, N, 2))
        q = np.empty((nb, N - 1, nq, 2))
        for (uu, qq, _, _), col, sel in seen:
            u[sel, :, col] = uu
            q[sel, :, :, col] = qq
        q = q.reshape(nb, N - 1, -1)
    # Sparse corrections at the kinks: each vehicle, each tyre, each kink.
    bs, ks, cols, taus, dcs, mb, mk, mc, mv = [], [], [], [], [], [], [], [], []
    for (_, _, (k, tau, dc), (km, mis)), col, sel in seen:
        bs.append(np.repeat(sel, k.size))
        ks.append(np.tile(k, sel.size))
        cols.append(np.full(sel.size * k.size, col))
        taus.append(np.tile(tau, sel.size))
        dcs.append(np.tile(dc, (sel.size, 1)))
        mb.append(np.repeat(sel, km.size))
        mk.append(np.tile(km, sel.size))
        mc.append(np.full(sel.size * km.size, col))
        mv.append(np.tile(mis, sel.size))
    b, col = np.concatenate(bs), np.concatenate(cols)
    e_kink = _kink_responses(A, B, h, b, col, np.concatenate(taus), np.concatenate(dcs),
                             series)
    mb, mc = np.concatenate(mb), np.concatenate(mc)
    e_mis = -Gb[mb, :, mc] * np.concatenate(mv)[:, None]
    corrections = (np.concatenate([b, mb]), np.concatenate(ks + mk),
                   np.concatenate([e_kink, e_mis]))
    s0 = np.zeros((nb, A.shape[1])) if s0 is None else s0
    states = _run_lifted(Phi, Ga, Gb, u, s0, Gv=Gq if D >= 2 else None,
                         v=q if D >= 2 else None, corrections=corrections)
    return states, u


def _oversampled_operators(A, B, h, M):
    """The first-order hold on a grid ``M`` times finer, folded into one output step.

    ``s[k+1] = Phi s[k] + Ga u[k] + Gb u[k+1] + Gv v[k]`` with ``v[k]`` the ``M - 1``
    interior fine samples of step ``k`` (columns ``(i - 1) m + input``): exactly the fine
    recursion, without ever holding the fine states.
    """
    phi, g1, g2 = discretize_foh(A, B, h / M)
    ga, gb = g1 - g2, g2
    nb, n, m = B.shape
    pw = np.empty((nb, M + 1, n, n))
    pw[:, 0] = np.eye(n)
    for i in range(M):
        pw[:, i + 1] = phi @ pw[:, i]
    i = np.arange(1, M)
    Gv = (pw[:, M - 1 - i] @ ga[:, None] + pw[:, M - i] @ gb[:, None])  # (nb, M-1, n, m)
    Gv = Gv.transpose(0, 2, 1, 3).reshape(nb, n, (M - 1) * m)
    return pw[:, M], pw[:, M - 1] @ ga, gb, Gv


def _simulate_foh(params, road, x_front, wheelbases, h, M):
    """States over a sampled road (first-order hold on a grid ``M`` times finer than the
    output); only output-rate arrays are kept."""
    A, B = state_space(params)
    nb = A.shape[0]
    N = x_front.size
    groups = np.unique(wheelbases)
    if groups.size == 1:
        u = wheel_inputs(road, x_front, float(groups[0]))
    else:
        u = np.stack([wheel_inputs(road, x_front, float(L)) for L in wheelbases])
    if M == 1:
        Phi, G1, G2 = discretize_foh(A, B, h)
        return _run_lifted(Phi, G1 - G2, G2, u, np.zeros((nb, N_STATE))), u
    Phi, Ga, Gb, Gv = _oversampled_operators(A, B, h, M)
    n = N_STATE
    # The interior samples enter through Gv: fold them into one n-vector per step, a
    # chunk of the drive at a time (the fine road is never held whole).
    f = np.empty((nb, N - 1, n))
    frac = np.arange(1, M) / M
    chunk = max(1, 2**17 // (M + nb * n))  # a few MB of temporaries per chunk
    for a in range(0, N - 1, chunk):
        z = slice(a, min(a + chunk, N - 1))
        xs = x_front[z, None] + (x_front[z.start + 1:z.stop + 1, None] - x_front[z, None]) * frac
        for L in groups:
            uf = np.stack([road(xs), road(xs - L)], axis=-1).reshape(xs.shape[0], -1)
            if groups.size == 1:
                np.matmul(uf, np.swapaxes(Gv, 1, 2), out=f[:, z])
            else:
                sel = np.nonzero(wheelbases == L)[0]
                f[sel, z] = uf @ np.swapaxes(Gv[sel], 1, 2)
    eye = np.broadcast_to(np.eye(n), (nb, n, n))
    return _run_lifted(Phi, Ga, Gb, u, np.zeros((nb, n)), Gv=eye, v=f), u


def time_grid(duration: float, rate: float) -> np.ndarray:
    """Uniform times ``0, 1/rate, ...`` up to and including ``duration``."""
    if not (np.isfinite(duration) and duration > 0):
        raise ValueError(f"duration must be > 0 s; got {duration!r}")
    if not (np.isfinite(rate) and rate > 0):
        raise ValueError(f"rate must be > 0 Hz; got {rate!r}")
    n = int(round(duration * rate)) + 1
    return np.arange(n) / rate


def simulate_road(
    params: VehicleParams,
    road: Road,
    t: np.ndarray,
    front_position: np.ndarray,
    *,
    method: str = "auto",
    oversample: int = 1,
) -> tuple[np.ndarray, np.ndarray]:
    """States over ``road`` with the front tyre at ``front_position`` at times ``t``.

    The one entry for tools that place the tyres themselves (aligned fits, speed scans):
    exact for a piecewise-polynomial road at constant speed, like :func:`simulate`.

    Parameters
    ----------
    params : vehicle or batch (B).
    road : the road.
    t : (N,) uniform times (s).
    front_position : (N,) front-tyre positions (m), or (B, N) one track per vehicle (own
        speed or start); uniform steps (constant speed) for the exact path.
    method, oversample : as :func:`simulate`.

    Returns
    -------
    ``states`` (B, N, 8) and ``u`` (N, 2) or (B, N, 2), the road under the tyres.
    """
    if method not in ("auto", "exact", "foh"):
        raise ValueError(f"method must be 'auto', 'exact' or 'foh'; got {method!r}")
    polynomial = isinstance(road, PiecewisePolynomialRoad)
    if method == "exact" and not polynomial:
        raise ValueError(f"method='exact' needs a piecewise-polynomial road; "
                         f"{type(road).__name__} is sampled: use method='foh'")
    if isinstance(oversample, bool) or oversample < 1 or int(oversample) != oversample:
        raise ValueError(f"oversample must be a positive integer; got {oversample!r}")
    t = np.asarray(t, dtype=float)
    if t.ndim != 1 or t.size < 2:
        raise ValueError("t must be a 1-D array of at least two times")
    h = float(t[1] - t[0])
    dt = np.diff(t)
    if not (h > 0 and np.ptp(dt) <= 1e-9 * h):
        raise ValueError("simulate_road needs a uniform time grid")
    xf = np.asarray(front_position, dtype=float)
    nb = params.batch_size or 1
    if xf.shape not in ((t.size,), (nb, t.size)):
        raise ValueError(f"front_position must have shape (N,) or (B, N) = ({nb}, {t.size}); "
                         f"got {xf.shape}")
    if xf.ndim == 2 and nb == 1:
        xf = xf[0]
    wheelbases = np.broadcast_to(np.asarray(params.wheelbase, dtype=float), (nb,))
    budget.require(budget.array_bytes(nb, t.size, N_STATE) * 4, "simulate: states")
    with _single_threaded_blas():
        if polynomial and method != "foh":
            steps = np.diff(xf, axis=-1)
            spread = np.max(steps, axis=-1) - np.min(steps, axis=-1)
            if np.any(spread > 1e-9 * np.abs(steps[..., 0]) + 1e-12):
                raise ValueError("the exact path needs a constant speed (uniform front_position "
                                 "steps); use method='foh'")
            A, B, ops, series = _EXACT_OPERATORS.get(params, h, max(1, road.degree))
            return _simulate_exact(A, B, road, xf, wheelbases, h, operators=(ops, series))
        if xf.ndim == 2:
            u = np.stack([wheel_inputs(road, xf[i], float(wheelbases[i])) for i in range(nb)])
            A, B = state_space(params)
            if oversample != 1:
                raise ValueError("oversample needs one front track for the whole batch")
            Phi, G1, G2 = discretize_foh(A, B, h)
            return _run_lifted(Phi, G1 - G2, G2, u, np.zeros((nb, N_STATE))), u
        return _simulate_foh(params, road, xf, wheelbases, h, int(oversample))


def simulate(
    params: VehicleParams | None = None,
    road: Road | None = None,
    speed: float = DEFAULT_SPEED,
    *,
    duration: float | None = None,
    rate: float = 1000.0,
    x0: float | None = None,
    oversample: int = 1,
    method: str = "auto",
) -> Response:
    """Drive the vehicle(s) over ``road`` at constant ``speed``.

    Parameters
    ----------
    params : vehicle or batch (default: Table 3 SUV).
    road : road profile (default: the paper's 4 cm x 40 cm bump at 5 m).
    speed : m/s.
    duration : output time span (s). By default long enough for the rear axle to
        cross the last road feature, plus TAIL_TIME (3 s).
    rate : output sample rate (Hz).
    x0 : front-tyre start position (m); by default the front tyre reaches the
        first road feature 0.5 s after the start.
    oversample : for the first-order hold only: internal steps per output step (the
        road is sampled ``oversample`` times finer; the hold's error falls as
        ``oversample^-2``). Only output-rate arrays are kept.
    method : ``"exact"`` -- a piecewise-polynomial road (bump, step, ramp, hump,
        cushion, pothole, composite) integrated exactly, kinks included
        (:func:`discretize_poly`); ``"foh"`` -- the road sampled and held linear
        between samples (ISO 8608, sine, measured profiles); ``"auto"`` (default):
        exact where the road allows it.
    """
    from halfcar.roads.profiles import ParabolicBump

    params = VehicleParams() if params is None else params
    road = ParabolicBump() if road is None else road
    if method not in ("auto", "exact", "foh"):
        raise ValueError(f"method must be 'auto', 'exact' or 'foh'; got {method!r}")
    feats = road.features
    if x0 is None:
        x0 = feats[0][0] - LEAD_TIME * speed if feats else 0.0
    if duration is None:
        end = feats[-1][1] if feats else x0 + 10.0 * speed
        duration = (end - x0 + float(np.max(params.wheelbase))) / speed + TAIL_TIME
    if isinstance(oversample, bool) or oversample < 1 or int(oversample) != oversample:
        raise ValueError(f"oversample must be a positive integer; got {oversample!r}")
    t = time_grid(duration, rate)
    xf = constant_speed_positions(t, speed, x0)
    states, u = simulate_road(params, road, t, xf, method=method, oversample=oversample)
    return Response(t=t, states=states, u=np.broadcast_to(u, states.shape[:2] + (2,)),
                    params=params, speed=speed, front_position=xf, road=road)
