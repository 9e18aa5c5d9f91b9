"""Minitab-style plots: main effects and interactions (the paper's Fig. 7),
predicted vs simulated, and the Pareto front. Matplotlib, Agg backend."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from halfcar.doe.study import display


def _figure(**kw):
    """A figure with its own Agg canvas: no pyplot, so no global figure state to import or
    close (each report figure is drawn once and written)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(**kw)
    FigureCanvasAgg(fig)
    return fig


def _margins(fig, left: float, bottom: float, top: float, right: float = 0.15,
             wspace: float = 0.2, hspace: float = 0.2) -> None:
    """Fixed margins in inches (not ``tight_layout``: it draws every tick label once more
    to measure it, which for a 4x4 panel matrix costs as much as writing the PNG)."""
    w, h = fig.get_size_inches()
    fig.subplots_adjust(left=left / w, right=1 - right / w, bottom=bottom / h, top=1 - top / h,
                        wspace=wspace, hspace=hspace)


def level_means(coded: np.ndarray, y: np.ndarray, j: int):
    """Levels of factor ``j`` and the mean response at each (data means, as Minitab plots)."""
    lv = np.round(coded[:, j], 9)
    levels = np.unique(lv)
    return levels, np.array([y[lv == v].mean() for v in levels])


def factor_label(name: str, unit: str | None = None) -> str:
    """``kfs (N/m)``: a factor axis in natural units."""
    if unit is None:
        from halfcar.vehicle.params import PARAM_UNITS

        unit = PARAM_UNITS.get(name, "")
    return f"{name} ({unit})" if unit else name


def _short(v: float) -> str:
    return f"{v:.4g}"


def main_effects_figure(coded: np.ndarray, natural: np.ndarray, table: dict,
                        factor_names: Sequence[str], title: str = ""):
    """The main-effects figure: x in natural units, labelled with the unit."""
    resp = list(table)
    k = len(factor_names)
    fig = _figure(figsize=(2.8 * k, 2.4 * len(resp)))
    axes = fig.subplots(len(resp), k, squeeze=False, sharey="row")
    for r, name in enumerate(resp):
        y, unit = display(name, np.asarray(table[name]))
        grand = y.mean()
        for j in range(k):
            lv, m = level_means(coded, y, j)
            nat = [natural[np.isclose(coded[:, j], v), j][0] for v in lv]
            ax = axes[r, j]
            ax.plot(nat, m, "o-", color="C0")
            ax.axhline(grand, color="0.6", lw=0.8, ls="--")
            ax.set_xticks(nat, [_short(v) for v in nat])
            if r == len(resp) - 1:
                ax.set_xlabel(factor_label(factor_names[j]), fontsize=8)
            if j == 0:
                ax.set_ylabel(f"{name}\n({unit})", fontsize=8)
            ax.tick_params(labelsize=7)
    fig.suptitle(title or "Main effects plot (data means)")
    _margins(fig, left=0.75, bottom=0.5, top=0.45, wspace=0.1, hspace=0.3)
    return fig


def main_effects(path: Path, coded: np.ndarray, natural: np.ndarray, table: dict,
                 factor_names: Sequence[str], title: str = "") -> Path:
    """One row per response, one panel per factor: mean response vs factor level."""
    fig = main_effects_figure(coded, natural, table, factor_names, title)
    fig.savefig(path, dpi=110)
    return path


def interactions_figure(coded: np.ndarray, y: np.ndarray, factor_names: Sequence[str],
                        response: str, natural: np.ndarray | None = None, reuse=None):
    """Interaction matrix: panel (row b, column a) = mean response vs factor a, one line per
    level of factor b; axes, ticks and legends in natural units when ``natural`` is given.

    ``reuse``: a figure this function drew for the same design and factors (another
    response): its panels keep their axes and ticks, and only the lines, legends and title
    are drawn anew. Building the 4x4 panels is a third of such a figure's cost; the picture
    is the same as a new figure's.
    """
    y, unit = display(response, np.asarray(y))
    nat = coded if natural is None else np.asarray(natural)
    k = len(factor_names)
    if reuse is not None:
        fig = reuse
        axes = np.array(fig.axes[:k * k], dtype=object).reshape(k, k)
        for ax in axes.flat:
            for line in list(ax.lines):
                line.remove()
            if ax.get_legend() is not None:
                ax.get_legend().remove()
            ax.relim()
    else:
        fig = _figure(figsize=(2.6 * k, 2.4 * k))
        axes = fig.subplots(k, k, squeeze=False, sharey=True)
    for a in range(k):
        for b in range(k):
            ax = axes[b, a]
            if reuse is not None and a == b:
                continue
            if a == b:
                ax.text(0.5, 0.5, factor_label(factor_names[a]).replace(" (", "\n("),
                        ha="center", va="center", transform=ax.transAxes, fontsize=9)
                ax.set_axis_off()  # a label cell: no ticks to build and draw
                continue
            for n, lvb in enumerate(np.unique(np.round(coded[:, b], 9))):
                sel = np.isclose(coded[:, b], lvb)
                lv, m = level_means(coded[sel], y[sel], a)
                xs = [nat[np.isclose(coded[:, a], v), a][0] for v in lv]
                vb = nat[sel, b][0]
                ax.plot(xs, m, "o-", ms=3, color=f"C{n}",
                        label=f"{factor_names[b]} = {_short(vb)}")
            if reuse is not None:
                ax.autoscale_view()
            else:
                xt = sorted({nat[i, a] for i in range(len(nat))})
                if len(xt) <= 5:
                    ax.set_xticks(xt, [_short(v) for v in xt])
                ax.tick_params(labelsize=6)
                ax.grid(alpha=0.3)
            if a == (1 if b == 0 else 0):  # one legend per row: the lines are row b's levels
                ax.legend(fontsize=6, title=factor_label(factor_names[b]), title_fontsize=6)
            if reuse is None and (b == k - 1 or (b == k - 2 and a == k - 1)):
                ax.set_xlabel(factor_label(factor_names[a]) if natural is not None
                              else f"{factor_names[a]} (coded)", fontsize=7)
    if k > 1 and reuse is None:  # row 0's first panel is a label cell: y labels on the next
        axes[0, 1].tick_params(labelleft=True)
    fig.suptitle(f"Interactions, {response} ({unit}): x = column factor, "
                 "lines = row factor")
    if reuse is None:
        _margins(fig, left=0.5, bottom=0.5, top=0.4, wspace=0.12, hspace=0.3)
    return fig


def interactions(path: Path, coded: np.ndarray, y: np.ndarray, factor_names: Sequence[str],
                 response: str, natural: np.ndarray | None = None) -> Path:
    """Interaction plot matrix: mean response vs factor i, one line per level of factor j.
    (Several responses of one design: :func:`interactions_many`, one figure redrawn.)"""
    fig = interactions_figure(coded, y, factor_names, response, natural)
    fig.savefig(path, dpi=110)
    return path


def interactions_many(paths: Sequence[Path], coded: np.ndarray, ys: Sequence[np.ndarray],
                      factor_names: Sequence[str], responses: Sequence[str],
                      natural: np.ndarray | None = None) -> list[Path]:
    """:func:`interactions` for several responses of one design: one figure, redrawn."""
    fig = None
    for path, y, response in zip(paths, ys, responses, strict=True):
        fig = interactions_figure(coded, y, factor_names, response, natural, reuse=fig)
        fig.savefig(path, dpi=110)
    return list(paths)


def pareto(path: Path, result) -> Path:
    """Comfort vs road holding, coloured by travel; front and original marked."""
    F, names = result.objectives, result.names
    fig = _figure(figsize=(6, 4.5))
    ax = fig.subplots()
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
    return path


def across_speeds(path: Path, df, response: str) -> Path:
    """% change vs original of ``response`` against speed, one line per candidate."""
    fig = _figure(figsize=(6, 4))
    ax = fig.subplots()
    for label, g in df[df["response"] == response].groupby("candidate"):
        ax.plot(g["speed_kmh"], g["change_pct"], "o-", label=label)
    ax.axhline(0, color="0.5", lw=0.8)
    ax.set_xlabel("speed (km/h)")
    ax.set_ylabel(f"{response}: % change vs original")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    return path
