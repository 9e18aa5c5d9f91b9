"""Exact discrete-time simulation of the linear half-car model, batched.

The road input is taken as piecewise linear between samples (first-order
hold). Over one step ``h`` the state then evolves exactly as::

    s[k+1] = Phi s[k] + G1 u[k] + G2 (u[k+1] - u[k])

with ``Phi = e^{Ah}``, ``G1 = int_0^h e^{A t} dt B`` and
``G2 = int_0^h e^{A t} (h - t)/h dt B``, all three read off one matrix
exponential of an augmented matrix (Van Loan's method). The only
approximation is the hold itself: exact for a road that is piecewise linear
between samples, otherwise converging as ``h^2``. On the paper's bump at 1 kHz the
hold's error (against ``solve_ivp`` at tight tolerances) is about 1e-5 of the peak
pitch, 3e-4 of the peak body acceleration and 1e-3 of the peak wheel velocity (the
bump's slope jumps at its edges); ``simulate(..., oversample=32)`` samples the road
32 times finer than the output and brings every state below 1e-6.

The recursion is lifted to blocks of :data:`BLOCK` steps (:func:`_run_blocked`):
a short loop over the block starts, then one batched matrix product for every
state of every vehicle. :func:`_run_loop` is the plain step-by-step reference.
"""

from __future__ import annotations

import contextlib
import threading

import numpy as np
import scipy.linalg

try:  # optional: a ROS install without it just runs BLAS with its default threads
    from threadpoolctl import ThreadpoolController
except ImportError:  # pragma: no cover
    ThreadpoolController = None

from .model import N_STATE, state_space
from .params import VehicleParams
from .response import Response
from .road import Road, constant_speed_positions, wheel_inputs

#: Speed (m/s) at which the Table 3 SUV reproduces the paper's 4.2628 m/s^2 peak
#: acceleration over its bump (4.57 km/h; the paper does not state its speed).
DEFAULT_SPEED = 4.57 / 3.6
#: Default time before the front tyre meets the first road feature (s).
LEAD_TIME = 0.5
#: Default time simulated after the rear tyre leaves the last feature (s).
SETTLE_TIME = 3.0
#: Steps per block of the lifted recursion (:func:`_run_blocked`).
BLOCK = 12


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


_BLAS: list = []  # BLAS libraries' thread controllers, found once
_BLAS_STATE = {"depth": 0, "saved": []}
_BLAS_LOCK = threading.Lock()


@contextlib.contextmanager
def _single_threaded_blas():
    """Run BLAS on one thread: the solver's products are small (8x8 systems, blocks of a
    few dozen columns), for which extra threads only add synchronisation -- on a busy
    machine, stalls of tens of ms even for the tiny exponentials and inverses.

    The setting is process-wide while a solve runs (nested and concurrent solves share
    it); the previous thread counts are restored when the last one ends.
    """
    if ThreadpoolController is None:  # pragma: no cover
        yield
        return
    with _BLAS_LOCK:
        if not _BLAS:  # inspecting the loaded libraries is slow: do it once
            _BLAS.extend(ThreadpoolController().select(user_api="blas").lib_controllers)
        if _BLAS_STATE["depth"] == 0:
            _BLAS_STATE["saved"] = [lib.get_num_threads() for lib in _BLAS]
            for lib in _BLAS:
                lib.set_num_threads(1)
        _BLAS_STATE["depth"] += 1
    try:
        yield
    finally:
        with _BLAS_LOCK:
            _BLAS_STATE["depth"] -= 1
            if _BLAS_STATE["depth"] == 0:
                for lib, n in zip(_BLAS, _BLAS_STATE["saved"], strict=True):
                    lib.set_num_threads(n)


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


def _block_operators(Phi, Ga, Gb, L):
    """Lifted form of ``L`` steps of ``s[k+1] = Phi s[k] + Ga u[k] + Gb u[k+1]``.

    Returns
    -------
    W : (nb, L*m + n, L*n) -- ``[u[0..L-1], s[0]] @ W`` flattens ``s[0..L-1]``.
    W_end : (nb, (L+1)*m, n) -- ``u[0..L] @ W_end`` is ``s[L]`` from ``s[0] = 0``.
    Phi_L : (nb, n, n) -- ``Phi^L``.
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
    W_in = C[:, :L, :L].transpose(0, 2, 4, 1, 3).reshape(nb, L * m, L * n)
    W_s = pw[:, :L].transpose(0, 3, 1, 2).reshape(nb, n, L * n)
    W_end = C[:, L].transpose(0, 1, 3, 2).reshape(nb, (L + 1) * m, n)
    return np.concatenate([W_in, W_s], axis=1), W_end, pw[:, L]


def _run_blocked(Phi, G1, G2, u, s0, block=BLOCK):
    """The same recursion as :func:`_run_loop`, lifted to blocks of ``block`` steps.

    Inside a block the state ``i`` steps in is ``Phi^i s_start`` plus a fixed linear
    map of the block's input samples (:func:`_block_operators`). So a short loop over
    the block starts (with ``Phi^block``) is followed by one batched matrix product
    that yields every state of every vehicle. Exact up to rounding: the same FOH
    recursion, only regrouped.
    """
    nb, n, m = G1.shape
    N = u.shape[-2]
    L = max(1, min(block, N - 1))
    nblk = -(-N // L)
    pad = nblk * L + 1 - N
    # Hold the last sample over the padding; the padded states are cut off below.
    u = np.concatenate([u, np.repeat(u[..., -1:, :], pad, axis=-2)], axis=-2)
    W, W_end, Phi_L = _block_operators(Phi, G1 - G2, G2, L)
    win = u[..., np.arange(nblk)[:, None] * L + np.arange(L + 1), :]  # (.., nblk, L+1, m)
    win = win.reshape(win.shape[:-2] + ((L + 1) * m,))
    if u.ndim == 2:  # the batch shares the road: one BLAS product for all block ends
        f_end = (win @ W_end.transpose(1, 0, 2).reshape(-1, nb * n)).reshape(nblk, nb, n)
        win = np.broadcast_to(win, (nb,) + win.shape)
    else:
        f_end = (win @ W_end).swapaxes(0, 1)
    S = np.empty((nblk, nb, n, 1))  # state at each block's start
    S[0, :, :, 0] = s0
    for j in range(nblk - 1):
        S[j + 1] = Phi_L @ S[j] + f_end[j, :, :, None]
    Z = np.concatenate([win[..., :L * m], S[..., 0].swapaxes(0, 1)], axis=2)
    return (Z @ W).reshape(nb, nblk * L, n)[:, :N]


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


def time_grid(duration: float, rate: float) -> np.ndarray:
    """Uniform times ``0, 1/rate, ...`` up to and including ``duration``."""
    if not (np.isfinite(duration) and duration > 0):
        raise ValueError(f"duration must be > 0 s; got {duration!r}")
    if not (np.isfinite(rate) and rate > 0):
        raise ValueError(f"rate must be > 0 Hz; got {rate!r}")
    n = int(round(duration * rate)) + 1
    return np.arange(n) / rate


def simulate(
    params: VehicleParams | None = None,
    road: Road | None = None,
    speed: float = DEFAULT_SPEED,
    *,
    duration: float | None = None,
    rate: float = 1000.0,
    x0: float | None = None,
    oversample: int = 1,
) -> Response:
    """Drive the vehicle(s) over ``road`` at constant ``speed``.

    Parameters
    ----------
    params : vehicle or batch (default: Table 3 SUV).
    road : road profile (default: the paper's 4 cm x 40 cm bump at 5 m).
    speed : m/s.
    duration : output time span (s). By default long enough for the rear axle to
        cross the last road feature and the body to settle for 3 s.
    rate : output sample rate (Hz).
    x0 : front-tyre start position (m); by default the front tyre reaches the
        first road feature 0.5 s after the start.
    oversample : internal steps per output step: the road is sampled ``oversample``
        times finer than the output (the hold's error falls as ``oversample^-2``).
    """
    from .road import ParabolicBump

    params = VehicleParams() if params is None else params
    road = ParabolicBump() if road is None else road
    feats = road.features
    if x0 is None:
        x0 = feats[0][0] - LEAD_TIME * speed if feats else 0.0
    if duration is None:
        end = feats[-1][1] if feats else x0 + 10.0 * speed
        duration = (end - x0 + float(np.max(params.wheelbase))) / speed + SETTLE_TIME
    if oversample < 1 or int(oversample) != oversample:
        raise ValueError(f"oversample must be a positive integer; got {oversample!r}")
    t = time_grid(duration, rate)
    tf = np.arange((t.size - 1) * oversample + 1) / (rate * oversample)
    xf = constant_speed_positions(tf, speed, x0)
    if params.batch_size is not None and np.ptp(params.wheelbase) > 0:
        # Wheelbase varies across the batch: each vehicle sees its own rear delay.
        u = np.stack([wheel_inputs(road, xf, float(L)) for L in params.wheelbase])
    else:
        u = wheel_inputs(road, xf, float(np.max(params.wheelbase)))
    states = simulate_inputs(params, tf, u)[:, ::oversample]
    u = u[..., ::oversample, :]
    return Response(t=t, states=states, u=np.broadcast_to(u, states.shape[:2] + (2,)),
                    params=params, speed=speed, front_position=xf[::oversample], road=road)
