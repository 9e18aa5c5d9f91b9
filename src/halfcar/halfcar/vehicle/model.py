"""The paper's 4-DOF half-car model as a linear state-space system.

Coordinates (the paper's, all about static equilibrium):

* ``x1``, ``x2`` -- front/rear unsprung-mass heave (m, + up),
* ``x3`` -- body heave at the CoG (m, + up),
* ``phi`` -- body pitch (rad, **+ nose-up**: the front of the body sits at
  ``x3 + lf*phi``). REP-103 pitch (rotation about +y, y to the left) is the
  opposite sign: ``pitch_rep103 = -phi``.

The state is ``s = [x1, x2, x3, phi, x1', x2', x3', phi']`` and the input is
the road height under the front and rear tyre ``u = [u1, u2]``.

Equations of motion (the paper's eqs. 1-4, corrected)::

    m1 x1'' + bf (x1' - x3' - lf phi') + kfs (x1 - x3 - lf phi) + kft (x1 - u1) = 0
    m2 x2'' + br (x2' - x3' + lr phi') + krs (x2 - x3 + lr phi) + krt (x2 - u2) = 0
    m3 x3'' - bf (x1' - x3' - lf phi') - br (x2' - x3' + lr phi')
            - kfs (x1 - x3 - lf phi) - krs (x2 - x3 + lr phi) = 0
    I3 phi'' - bf lf (x1' - x3' - lf phi') + br lr (x2' - x3' + lr phi')
             - kfs lf (x1 - x3 - lf phi) + krs lr (x2 - x3 + lr phi) = 0

Two corrections to the printed equations:

1. The paper prints the tyre term of eqs. 1-2 as ``- k_t (x - u)``: a tyre that
   pulls the wheel further *away* from the road the more it is compressed.
   That is a negative stiffness, and the system is unstable (see
   :func:`printed_form_matrices` and its test). The tyre is a spring, ``+k_t (x - u)``.
2. Eq. 4 prints ``l_2`` inside the rear damper term; the model has no
   ``l_2`` -- it is ``l_r`` (Table 3's ``l_1 & l_2`` are ``l_f`` and ``l_r``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from halfcar.vehicle.params import SecondOrderSystem, VehicleParams, second_order

N_DOF = 4
N_STATE = 8
STATE_NAMES = ("x1", "x2", "x3", "phi", "x1_dot", "x2_dot", "x3_dot", "phi_dot")


def state_space(params: VehicleParams) -> tuple[np.ndarray, np.ndarray]:
    """Continuous-time ``s' = A s + B u``: ``A`` is ``(B, 8, 8)``, ``B`` is ``(B, 8, 2)``."""
    return _first_order(second_order(params))


def _first_order(sys: SecondOrderSystem) -> tuple[np.ndarray, np.ndarray]:
    nb = sys.batch
    Minv = np.linalg.inv(sys.M)
    A = np.zeros((nb, N_STATE, N_STATE))
    A[:, :4, 4:] = np.eye(4)
    A[:, 4:, :4] = -Minv @ sys.K
    A[:, 4:, 4:] = -Minv @ sys.C
    Bm = np.zeros((nb, N_STATE, 2))
    Bm[:, 4:, :] = Minv @ sys.Kt
    return A, Bm


def printed_form_matrices(params: VehicleParams) -> tuple[np.ndarray, np.ndarray]:
    """``(A, B)`` of the equations *as printed* (tyre term ``-k_t (x - u)``).

    Kept only to show why the correction is needed: this system has an
    eigenvalue with a positive real part for any positive tyre stiffness
    larger than the suspension's.
    """
    sys = second_order(params)
    K = sys.K.copy()
    p = params.arrays()
    K[:, 0, 0] = p["kfs"] - p["kft"]
    K[:, 1, 1] = p["krs"] - p["krt"]
    return _first_order(SecondOrderSystem(sys.M, sys.C, K, -sys.Kt))


@dataclass(frozen=True)
class Modes:
    """Modal properties of each vehicle of a batch, sorted by frequency.

    ``undamped_hz`` is from the undamped generalised eigenproblem ``K v = w^2 M v``
    (sorted by itself); ``damped_hz`` and ``damping_ratio`` are from the eigenvalues
    of ``A``, sorted by the modulus ``wn`` of the eigenvalue. ``damped_hz`` is 0 for an
    overdamped mode (``damping_ratio >= 1``).
    """

    undamped_hz: np.ndarray  # (B, 4)
    damped_hz: np.ndarray  # (B, 4)
    damping_ratio: np.ndarray  # (B, 4)
    shapes: np.ndarray  # (B, 4, 4) undamped mode shapes, columns, mass-normalised
    natural_hz: np.ndarray  # (B, 4) |lambda| / 2 pi of each damped mode (same order as damped_hz)


def modes(params: VehicleParams) -> Modes:
    """Undamped and damped natural frequencies, damping ratios and mode shapes."""
    sys = second_order(params)
    # Symmetric generalised eigenproblem via the Cholesky factor of the (diagonal) M.
    m_isqrt = 1.0 / np.sqrt(np.diagonal(sys.M, axis1=1, axis2=2))
    Ks = sys.K * m_isqrt[:, :, None] * m_isqrt[:, None, :]
    w2, vs = np.linalg.eigh(Ks)
    shapes = vs * m_isqrt[:, :, None]
    undamped = np.sqrt(np.clip(w2, 0, None)) / (2 * np.pi)

    A, _ = _first_order(sys)
    lam = np.linalg.eigvals(A)
    wn, zeta, wd = np.array([_pair_roots(row) for row in lam]).transpose(1, 0, 2)
    return Modes(undamped, wd / (2 * np.pi), zeta, shapes, wn / (2 * np.pi))


def _pair_roots(lam: np.ndarray) -> np.ndarray:
    """``(wn, zeta, wd)`` of each mode from one vehicle's eigenvalues, sorted by ``wn``.

    An underdamped mode is a conjugate pair ``-zeta wn +- i wd`` (LAPACK returns exact
    conjugates, so the one with positive imaginary part stands for it). An overdamped
    mode is two real roots ``r1 r2 = wn^2``, ``r1 + r2 = -2 zeta wn``; which real roots
    belong together is not defined for a coupled system, so they are paired in order
    of magnitude.
    """
    up = lam[lam.imag > 0]
    real = lam.real[lam.imag == 0]
    real = real[np.argsort(np.abs(real))]
    r1, r2 = real[0::2], real[1::2]
    w_real = np.sqrt(np.abs(r1 * r2))
    wn = np.concatenate([np.abs(up), w_real])
    zeta = np.concatenate([-up.real / np.abs(up), -(r1 + r2) / (2 * w_real)])
    wd = np.concatenate([up.imag, np.zeros(r1.size)])
    order = np.argsort(wn)
    return np.array([wn[order], zeta[order], wd[order]])


#: Fraction of its initial amplitude at which a decaying mode counts as settled (the quiet
#: window after a bump): below a phone's noise (a 4 cm bump peaks near 1 g; 1 % is 0.1 m/s^2).
SETTLED_FRACTION = 0.01
#: Fraction left when the free response counts as at rest: a simulation may stop there and
#: hold the last state (the error is far below any sensor's noise and quantisation). 1e-5
#: rather than 1e-4 leaves margin for a fit that softens the damping it started from: at
#: half the decay rate the cut is still at 0.3 % of the peak (6.2 s for Table 3).
REST_FRACTION = 1e-5


def decay_rates(params: VehicleParams) -> np.ndarray:
    """``(B, 8)`` decay rate (1/s) of each eigenvalue of ``A``: ``-Re(lambda)``.

    An underdamped mode decays as ``exp(-zeta wn t)``; an overdamped one as the slower of its
    two real roots, ``wn (zeta - sqrt(zeta^2 - 1))``. Both are ``-Re(lambda)`` of an eigenvalue,
    so no mode pairing is needed (unlike :func:`modes`).
    """
    A, _ = state_space(params)
    return -np.linalg.eigvals(A).real


def settle_time(params: VehicleParams, fraction: float = SETTLED_FRACTION):
    """Time (s) for the slowest mode of the car to decay to ``fraction`` of its amplitude.

    ``ln(1 / fraction) / sigma_min`` with ``sigma_min`` the smallest decay rate of
    :func:`decay_rates` (a single-DOF oscillator gives ``ln(1/f) / (zeta wn)``). The one
    settle time of the package: how long after the rear tyre leaves the last road feature the
    free response lasts (a float for a single vehicle, an array for a batch).
    """
    fraction = float(fraction)
    if not 0.0 < fraction < 1.0:
        raise ValueError(f"settle fraction must be in (0, 1); got {fraction!r}")
    sigma = np.min(decay_rates(params), axis=-1)
    if np.any(sigma <= 0):
        raise ValueError("a mode of this vehicle does not decay (zero or negative damping): "
                         "it never settles")
    t = np.log(1.0 / fraction) / sigma
    return float(t[0]) if params.batch_size is None else t
