"""Minitab-style plots: main effects and interactions (the paper's Fig. 7),
predicted vs simulated, and the Pareto front. Matplotlib, Agg backend."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from .study import display


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def level_means(coded: np.ndarray, y: np.ndarray, j: int):
    """Levels of factor ``j`` and the mean response at each (data means, as Minitab plots)."""
    lv = np.round(coded[:, j], 9)
    levels = np.unique(lv)
    return levels, np.array([y[lv == v].mean() for v in levels])


def main_effects(path: Path, coded: np.ndarray, natural: np.ndarray, table: dict,
                 factor_names: Sequence[str], title: str = "") -> Path:
    """One row per response, one panel per factor: mean response vs factor level."""
    plt = _plt()
    resp = list(table)
    k = len(factor_names)
    fig, axes = plt.subplots(len(resp), k, figsize=(2.6 * k, 2.3 * len(resp)), squeeze=False,
                             sharey="row")
    for r, name in enumerate(resp):
        y, unit = display(name, np.asarray(table[name]))
        grand = y.mean()
        for j in range(k):
            lv, m = level_means(coded, y, j)
            nat = [natural[np.isclose(coded[:, j], v), j][0] for v in lv]
            ax = axes[r, j]
            ax.plot(nat, m, "o-", color="C0")
            ax.axhline(grand, color="0.6", lw=0.8, ls="--")
            if r == len(resp) - 1:
                ax.set_xlabel(factor_names[j])
            if j == 0:
                ax.set_ylabel(f"{name}\n({unit})", fontsize=8)
            ax.tick_params(labelsize=7)
    fig.suptitle(title or "Main effects plot (data means)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def interactions(path: Path, coded: np.ndarray, y: np.ndarray, factor_names: Sequence[str],
                 response: str) -> Path:
    """Interaction plot matrix: mean response vs factor i, one line per level of factor j."""
    plt = _plt()
    y, unit = display(response, np.asarray(y))
    k = len(factor_names)
    fig, axes = plt.subplots(k, k, figsize=(2.3 * k, 2.1 * k), squeeze=False, sharey=True)
    for a in range(k):
        for b in range(k):
            ax = axes[b, a]
            if a == b:
                ax.text(0.5, 0.5, factor_names[a], ha="center", va="center",
                        transform=ax.transAxes)
                ax.set_xticks([])
                continue
            for n, lvb in enumerate(np.unique(np.round(coded[:, b], 9))):
                sel = np.isclose(coded[:, b], lvb)
                lv, m = level_means(coded[sel], y[sel], a)
                ax.plot(lv, m, "o-", ms=3, color=f"C{n}", label=f"{factor_names[b]}={lvb:+g}")
            ax.tick_params(labelsize=6)
            if a == (1 if b == 0 else 0):  # one legend per row: the lines are row b's levels
                ax.legend(fontsize=5)
            if b == k - 1 or (b == k - 2 and a == k - 1):
                ax.set_xlabel(f"{factor_names[a]} (coded)", fontsize=7)
    fig.suptitle(f"Interaction plot for {response} ({unit}): x = column factor, "
                 f"lines = row factor levels")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def pareto(path: Path, result) -> Path:
    """Comfort vs road holding, coloured by travel; front and original marked."""
    plt = _plt()
    F, names = result.objectives, result.names
    fig, ax = plt.subplots(figsize=(6, 4.5))
    sc = ax.scatter(F[:, 0], F[:, 1], c=F[:, 2] if F.shape[1] > 2 else None, s=8, alpha=0.35,
                    cmap="viridis")
    fr = result.front
    ax.scatter(F[fr, 0], F[fr, 1], facecolors="none", edgecolors="C3", s=28,
               label="non-dominated")
    ax.plot(result.original[0], result.original[1], "k*", ms=12, label="original")
    ax.set_xlabel(names[0])
    ax.set_ylabel(names[1])
    if F.shape[1] > 2:
        fig.colorbar(sc, label=names[2])
    ax.legend(fontsize=8)
    ax.set_title(f"Pareto sweep, {result.scenario.name}")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def across_speeds(path: Path, df, response: str) -> Path:
    """% change vs original of ``response`` against speed, one line per candidate."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6, 4))
    for label, g in df[df["response"] == response].groupby("candidate"):
        ax.plot(g["speed_kmh"], g["change_pct"], "o-", label=label)
    ax.axhline(0, color="0.5", lw=0.8)
    ax.set_xlabel("speed (km/h)")
    ax.set_ylabel(f"{response}: % change vs original")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
