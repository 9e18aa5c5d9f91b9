"""Compiled kernels of the two hot loops (numba), with the numpy code as the reference.

* :func:`linear_recursion` -- ``s[k+1] = Phi s[k] + Ga u[k] + Gb u[k+1] + Gv v[k] (+ e[k])``
  step by step for each vehicle: the 8x8 recursion the lifted numpy form
  (:func:`halfcar.sim.solver._run_lifted`) regroups into batched products. For small batches
  the numpy form's cost is a fixed number of numpy calls, not arithmetic; compiled, the
  recursion is ~110 multiply-adds a step.
* :func:`pec_loop` -- the effects integrator's predictor-corrector over the coarse steps
  (:func:`halfcar.sim.effects_sim._pec_loop`) with the force laws of the library's
  state-dependent effects (damper asymmetry, Coulomb friction, progressive spring and
  bump stop, wheel lift-off) compiled in. Effects without a compiled law (a user's own,
  or a subclass of a library effect) keep the numpy loop.

Both agree with the numpy reference to rounding (tests assert <= 1e-12 of each state's
peak on random vehicles, roads and effects). Compiled with ``cache=True``: the machine code
is written next to this file (``__pycache__``; numba falls back to a per-user cache folder
where that is read-only), so only the first run on a machine compiles (~10 s), and numba
itself is imported only when a kernel is first used (``halfcar --help`` never loads it).

``HALFCAR_COMPILED=0`` in the environment (or :func:`disabled`) selects the numpy path; if
numba cannot be imported the numpy path is used and one line is logged.
"""

from __future__ import annotations

import contextlib
import importlib
import logging
import os
import threading

import numpy as np

_log = logging.getLogger(__name__)
_STATE = {"kernels": None, "off": 0}
_LOCK = threading.Lock()

#: Batches up to this many vehicles take the compiled linear recursion; larger ones the
#: lifted numpy products (measured: bench/bench_solver.py --kernel-sweep; the compiled loop
#: costs ~40 ns per vehicle-step, the lifted form ~35 ns at 81 vehicles and less beyond).
LINEAR_MAX_BATCH = 96


def enabled() -> bool:
    """True when the compiled kernels are to be used (numba importable, not switched off)."""
    if _STATE["off"] or os.environ.get("HALFCAR_COMPILED", "1") == "0":
        return False
    return _kernels() is not None


def loaded() -> bool:
    """True when the kernels are enabled and already imported in this process.

    Importing numba and loading the kernels costs ~0.6 s CPU and ~100 MB once per process,
    more than a process of small linear solves gains, so only the effects integrator (whose
    numpy loop is 5-10x slower) imports them by default (measured: ``halfcar doe
    --paper-example`` 10 % slower when its linear solves imported numba).
    """
    k = _STATE["kernels"]
    return bool(k) and not _STATE["off"] and os.environ.get("HALFCAR_COMPILED", "1") != "0"


def linear_enabled() -> bool:
    """True when linear solves take the compiled recursion (``HALFCAR_COMPILED_LINEAR=1``).

    Off by default so that a linear solve's numbers never depend on what ran before in the
    process: the compiled recursion agrees with the lifted numpy products to ~1e-14 of the
    peak, not bit for bit, and choosing it "once numba is loaded" made a DOE's last digits
    differ between a Dask worker and the process that had run an effects simulation first.
    Its gain is small (1.3-1.6x on a ~1 ms solve, docs/performance.md); when it is asked for,
    numba is imported on the first linear solve.
    """
    return os.environ.get("HALFCAR_COMPILED_LINEAR", "0") == "1" and enabled()


@contextlib.contextmanager
def disabled():
    """Run the numpy reference path inside the block (tests compare the two)."""
    with _LOCK:
        _STATE["off"] += 1
    try:
        yield
    finally:
        with _LOCK:
            _STATE["off"] -= 1


def _kernels():
    k = _STATE["kernels"]
    if k is None:
        with _LOCK:
            if _STATE["kernels"] is None:
                try:
                    _STATE["kernels"] = importlib.import_module(__package__ + "._numba_kernels")
                except Exception as exc:  # ImportError, or an llvmlite that cannot load
                    _log.warning("halfcar: numba unavailable (%s); using the numpy path", exc)
                    _STATE["kernels"] = False
            k = _STATE["kernels"]
    return k or None


# -- linear recursion -------------------------------------------------------------------------

def linear_recursion(Phi, Ga, Gb, u, s0, Gv=None, v=None, corrections=None) -> np.ndarray:
    """``s[k+1] = Phi s[k] + Ga u[k] + Gb u[k+1] + Gv v[k]`` plus sparse ``corrections``,
    compiled; arguments as :func:`halfcar.sim.solver._run_lifted`. Returns ``(nb, N, n)``."""
    nb, n, m = Ga.shape
    u = np.ascontiguousarray(u if u.ndim == 3 else u[None], dtype=float)
    N = u.shape[1]
    if v is None:
        Gv = np.zeros((nb, n, 0))
        v = np.zeros((1, max(N - 1, 0), 0))
    else:
        v = np.ascontiguousarray(v if v.ndim == 3 else v[None], dtype=float)
    if corrections is None:
        cb = np.zeros(0, dtype=np.int64)
        ck, ce = cb, np.zeros((0, n))
    else:
        cb, ck, ce = corrections
        order = np.lexsort((ck, cb))
        cb, ck, ce = cb[order], ck[order], ce[order]
    starts = np.searchsorted(cb, np.arange(nb + 1)).astype(np.int64)
    out = np.empty((nb, N, n))
    _kernels().linear_recursion(
        np.ascontiguousarray(Phi), np.ascontiguousarray(Ga), np.ascontiguousarray(Gb),
        np.ascontiguousarray(Gv), u, v, np.ascontiguousarray(s0, dtype=float),
        starts, np.ascontiguousarray(ck, dtype=np.int64), np.ascontiguousarray(ce), out)
    return out


def poly_track(road, x: np.ndarray, D: int):
    """:func:`halfcar.sim.solver._poly_track` in one compiled pass over the samples (the
    same structure; ``u`` is the road's own heights, as there). Agrees with it to rounding
    (tests/test_compiled.py); used where the compiled linear recursion is."""
    breaks, coeffs = road._cached_pieces()
    if coeffs.shape[1] < D + 1:
        coeffs = np.pad(coeffs, ((0, 0), (0, D + 1 - coeffs.shape[1])))
    x = np.ascontiguousarray(x, dtype=float)
    u = road(x)
    comb, fact = _comb_fact(D)
    q, special, mis, kink, tau, dcoef = _kernels().poly_track(
        np.ascontiguousarray(breaks, dtype=float), np.ascontiguousarray(coeffs, dtype=float),
        x, np.ascontiguousarray(u, dtype=float), int(D), comb, fact)
    return u, q, (kink, tau, dcoef), (special, mis)


def _comb_fact(D: int):
    """``C(i, j)`` for ``i, j <= D`` and ``j!`` (floats), kept per degree."""
    hit = _COMB.get(D)
    if hit is None:
        import math

        comb = np.array([[math.comb(i, j) if i >= j else 0 for j in range(D + 1)]
                         for i in range(D + 1)], dtype=float)
        fact = np.array([math.factorial(j) for j in range(D + 1)], dtype=float)
        hit = _COMB[D] = (comb, fact)
    return hit


_COMB: dict = {}


# -- effects integrator -----------------------------------------------------------------------

#: Columns of the per-member law parameters handed to the kernel.
_LAW_COLUMNS = ("ab_f", "ab_r", "fc_f", "fc_r", "inv_eps", "k3_f", "k3_r", "kbs", "gap",
                "ktn_f", "ktn_r", "pre_f", "pre_r")
#: Law flags: damper asymmetry, Coulomb friction, cubic spring, bump stop, wheel lift-off.
_N_FLAGS = 5


def _law_table():
    from halfcar.effects.library import (
        CoulombFriction,
        DamperAsymmetry,
        ProgressiveSpring,
        WheelLiftoff,
    )

    def asym(ctx, P, F):
        ab = -ctx.v["asymmetry"][:, 0, None] * ctx.pair("bf", "br", "p")[:, 0]
        P[:, 0:2] = ab
        F[0] = True

    def coulomb(ctx, P, F):
        P[:, 2:4] = ctx.pair("force_front", "force_rear")[:, 0]
        P[:, 4] = 1.0 / ctx.v["v_eps"][:, 0]
        F[1] = True

    def spring(ctx, P, F):
        P[:, 5:7] = ctx.pair("k3_front", "k3_rear")[:, 0]
        P[:, 7] = ctx.v["bumpstop_k"][:, 0]
        P[:, 8] = ctx.v["bumpstop_gap"][:, 0]
        F[2] = True
        F[3] = bool(np.any(ctx.v["bumpstop_k"]))

    def liftoff(ctx, P, F):
        f = ctx.v["unload_factor"][:, 0, None]
        safe = np.where(f > 0, f, 1.0)
        P[:, 9:11] = -ctx.pair("kft", "krt", "p")[:, 0]
        P[:, 11:13] = np.where(f > 0, ctx.static_tyre_load[:, 0] / safe, np.inf)
        F[4] = True

    return {DamperAsymmetry: asym, CoulombFriction: coulomb, ProgressiveSpring: spring,
            WheelLiftoff: liftoff}


def force_laws(pairs, nb: int):
    """``(P, flags, smap, gen)`` for the compiled integrator, or None when an effect in
    ``pairs`` (``(effect, ctx)``) has no compiled law (then the numpy loop runs).

    Matched on the exact library class: a subclass may change the force law."""
    if not pairs or not enabled():
        return None
    table = _law_table()
    P = np.zeros((nb, len(_LAW_COLUMNS)))
    flags = np.zeros(_N_FLAGS, dtype=np.bool_)
    seen = set()
    for e, ctx in pairs:
        fill = table.get(type(e))
        if fill is None or type(e) in seen or e.n_states:
            return None
        seen.add(type(e))
        fill(ctx, P, flags)
    ctx = pairs[0][1]
    smap = np.ascontiguousarray(ctx.suspension_map)
    gen = np.ascontiguousarray(ctx.shared["suspension_gen"])
    return P, flags, smap, gen


def pec_loop(s0, PhiHT, G1fT, WaH, WbH, wc, u_coarse, laws):
    """The integrator's PEC steps with compiled force laws (see :func:`force_laws`).

    ``s0`` (nb, 8) start state; ``PhiHT, G1fT, WaH, WbH`` the coarse step's transposed
    matrices (as :func:`halfcar.sim.effects_sim._pec_loop`); ``wc`` (nb, K, 8) the road's part
    of each coarse step; ``u_coarse`` (nb or 1, K+1, 2) the road under the tyres at the
    coarse points. Returns coarse states (nb, K+1, 8) and generalised forces (nb, K+1, 4).
    """
    P, flags, smap, gen = laws
    nb = s0.shape[0]
    K = wc.shape[1]
    n = s0.shape[1]
    M = np.concatenate([np.concatenate([PhiHT, PhiHT], axis=2),
                        np.concatenate([G1fT, WaH], axis=2)], axis=1)  # (nb, n+4, 2n)
    SF = np.empty((nb, K + 1, n + 4))
    _kernels().pec_loop(np.ascontiguousarray(s0, dtype=float), np.ascontiguousarray(M),
                        np.ascontiguousarray(wc), np.ascontiguousarray(WbH),
                        np.ascontiguousarray(u_coarse, dtype=float), P, flags, smap, gen, SF)
    return SF[..., :n], SF[..., n:]


def warm_up() -> float:
    """Load (or compile, on a machine's first run) every kernel; returns the seconds taken."""
    import time

    t0 = time.perf_counter()
    if enabled():
        _kernels().warm_up()
    return time.perf_counter() - t0
