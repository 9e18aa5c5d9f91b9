"""Sparse regression of a model residual on candidate physical terms (SINDy-style).

When no library effect explains what the model misses, the *form* of the
missing force can still be hinted at. The measured-minus-model body
accelerations give the unexplained heave force and pitch moment,

    dF = m3 * d(x3''),    dM = I3 * d(phi''),

which split into an unexplained force at each axle (``dF = dF_f + dF_r``,
``dM = lf dF_f - lr dF_r``). Each axle force is regressed on a small library of
candidate terms of that suspension's deflection and velocity (``v``,
``sign(v)``, ``|v| v``, ``d``, ``d^3``, ...) with sequentially thresholded least
squares (STLSQ, Brunton et al. 2016), which keeps only the terms that matter.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: Candidate terms: name -> (function of (deflection, velocity), unit of the coefficient).
CANDIDATES = {
    "v": (lambda d, v: v, "N s/m", "viscous damping"),
    "sign(v)": (lambda d, v: np.tanh(v / 0.01), "N", "dry (Coulomb) friction"),
    "|v|v": (lambda d, v: np.abs(v) * v, "N s^2/m^2", "quadratic (orifice) damping"),
    "max(v,0)": (lambda d, v: np.maximum(v, 0.0), "N s/m", "damping asymmetry (rebound)"),
    "d": (lambda d, v: d, "N/m", "linear stiffness"),
    "d^3": (lambda d, v: d**3, "N/m^3", "progressive spring"),
    "|d|d": (lambda d, v: np.abs(d) * d, "N/m^2", "quadratic stiffening"),
}


@dataclass
class SparseTerm:
    axle: str
    term: str
    coefficient: float
    unit: str
    meaning: str
    share: float  # fraction of the residual force variance this term explains

    def describe(self) -> str:
        return (f"residual force at the {self.axle} ~ {self.coefficient:+.4g} {self.unit} * "
                f"{self.term} ({self.meaning}; explains {100 * self.share:.0f} % of it)")


def stlsq(theta: np.ndarray, y: np.ndarray, threshold: float = 0.1, max_iter: int = 10):
    """Sequentially thresholded least squares on column-normalised ``theta``.

    ``threshold`` is relative: a term is dropped when its normalised
    coefficient is below ``threshold`` times the largest one.
    Returns coefficients in the units of the original columns.
    """
    theta = np.asarray(theta, dtype=float)
    y = np.asarray(y, dtype=float)
    scale = np.linalg.norm(theta, axis=0)
    scale[scale == 0] = 1.0
    X = theta / scale
    active = np.ones(X.shape[1], dtype=bool)
    xi = np.zeros(X.shape[1])
    for _ in range(max_iter):
        xi = np.zeros(X.shape[1])
        if not active.any():
            break
        xi[active] = np.linalg.lstsq(X[:, active], y, rcond=None)[0]
        keep = np.abs(xi) >= threshold * np.max(np.abs(xi))
        if np.array_equal(keep, active):
            break
        active = keep
    return xi / scale


def axle_residual_forces(d_heave_acc, d_pitch_acc, m3, I3, lf, lr):
    """Split unexplained body accelerations into front and rear axle forces (N)."""
    dF = m3 * np.asarray(d_heave_acc)
    dM = I3 * np.asarray(d_pitch_acc)
    L = lf + lr
    front = (dM + lr * dF) / L
    rear = (lf * dF - dM) / L
    return front, rear


def explain_residual(
    front_force, rear_force, front_deflection, front_velocity, rear_deflection, rear_velocity,
    *, threshold: float = 0.15, min_share: float = 0.2,
) -> list[SparseTerm]:
    """Sparse terms that explain the axle residual forces, strongest first.

    Deflections and velocities are of the *suspension* (body minus axle),
    positive in extension. Terms explaining less than ``min_share`` of an
    axle's residual variance are left out.
    """
    out = []
    for axle, f, d, v in (("front axle", front_force, front_deflection, front_velocity),
                          ("rear axle", rear_force, rear_deflection, rear_velocity)):
        f = np.asarray(f, dtype=float)
        if not np.any(f):
            continue
        names = list(CANDIDATES)
        theta = np.column_stack([CANDIDATES[n][0](np.asarray(d), np.asarray(v)) for n in names])
        xi = stlsq(theta, f, threshold)
        total = float(np.sum((f - f.mean()) ** 2)) or 1.0
        for j in np.flatnonzero(xi):
            contrib = theta[:, j] * xi[j]
            share = 1.0 - float(np.sum((f - contrib) ** 2)) / total
            if share >= min_share:
                _, unit, meaning = CANDIDATES[names[j]]
                out.append(SparseTerm(axle, names[j], float(xi[j]), unit, meaning, share))
    return sorted(out, key=lambda s: -s.share)
