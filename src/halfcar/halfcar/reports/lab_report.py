"""Reports of the lab loop and of a diagnosis: tables, plots, Markdown, HTML and JSON.

What :func:`halfcar.loop.lab.run_lab` and :func:`halfcar.analysis.diagnose.diagnose` found,
written for a reader: the step history and the parameters of each model
(:func:`history_table`, :func:`parameter_table`), the candidates' ranking, the overlay and
history plots, and the whole report (:func:`write_lab_report`, :func:`write_diagnosis_report`).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from halfcar.analysis.compare import CHANNEL_LABELS, CHANNEL_UNITS
from halfcar.analysis.diagnose import Diagnosis
from halfcar.loop.experiment import Experiment
from halfcar.loop.lab import (
    LabResult,
    _mean,
    effects_yaml,
)


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def compare_models(experiment: Experiment, results) -> list:
    """Model vs measurement (:meth:`Experiment.compare` of the first drive) of each FitResult
    at its own alignment (no refit), through the experiment's sensor chain."""
    return [experiment.calibrated(r).compare() for r in results]


def plot_overlay(path, comparisons, labels, title="") -> Path:
    """Measured samples and several models' predictions, one panel per channel."""
    plt = _plt()
    first = comparisons[0]
    chans = list(first.channels)
    fig, axes = plt.subplots(len(chans), 1, sharex=True, figsize=(9, 2.3 * len(chans)),
                             squeeze=False)
    styles = [("C3", "--"), ("C2", "-"), ("C0", "-"), ("C1", "-")]
    for ax, c in zip(axes[:, 0], chans, strict=True):
        ax.plot(first.t, first.measured[c], ".", ms=3, color="k", label="measured")
        for (col, ls), r, lab in zip(styles, comparisons, labels, strict=False):
            tf, mf = r.fine if r.fine is not None else (r.t, r.model)
            ax.plot(tf, mf[c], ls, color=col, lw=1.2,
                    label=f"{lab} (fit {r.channels[c]['fit_percent']:.1f} %)")
        ax.set_ylabel(f"{CHANNEL_LABELS.get(c, c)}\n({CHANNEL_UNITS.get(c, '')})", fontsize=8)
        ax.legend(fontsize=7, loc="upper right")
        # zoom on the bump: the interesting part of a long drive
        tb = first.nuisance["t_bump"]
        ax.set_xlim(max(first.t[0], tb - 1.0), min(first.t[-1], tb + 5.0))
    axes[-1, 0].set_xlabel("time (s, data clock)")
    if title:
        axes[0, 0].set_title(title, fontsize=10)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_history(path, result: LabResult) -> Path:
    """Fit % and RMS error (in units of the noise std) per step: the error falls."""
    plt = _plt()
    steps = result.steps
    x = np.arange(len(steps))
    ticks = ["base" if s.added is None else f"+ {s.added}" for s in steps]
    chans = list(steps[0].fit_percent)
    fig, ax = plt.subplots(1, 3, figsize=(11, 3.4))
    for c in chans:
        ax[0].plot(x, [s.fit_percent[c] for s in steps], "o-", label=CHANNEL_LABELS.get(c, c))
        ax[1].plot(x, [s.rmse[c] / s.noise[c] for s in steps], "o-",
                   label=CHANNEL_LABELS.get(c, c))
    ax[0].plot(x, [s.fit_percent_mean for s in steps], "ks-", lw=2, label="mean")
    ax[0].set_ylabel("fit % (higher is better)")
    ax[1].axhline(1.0, color="grey", ls=":", label="noise level")
    ax[1].set_ylabel("RMS error / noise std")
    ax[2].semilogy(x, [s.reduced_chi2 for s in steps], "ks-", lw=2)
    ax[2].axhline(1.0, color="grey", ls=":", label="noise level (1)")
    ax[2].set_ylabel("reduced chi-square (log)")
    # plain numbers (1, 2, 5) on the log axis, not 2 x 10^0
    from matplotlib.ticker import FuncFormatter, LogLocator

    ax[2].yaxis.set_major_locator(LogLocator(subs=(1.0, 2.0, 5.0)))
    ax[2].yaxis.set_minor_formatter(FuncFormatter(lambda v, _: ""))
    ax[2].yaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
    ax[2].legend(fontsize=7)
    for a in ax:
        a.set_xticks(x, ticks, rotation=20, fontsize=8)
        a.grid(alpha=0.3)
    ax[0].legend(fontsize=7)
    ax[1].legend(fontsize=7)
    fig.suptitle("the error falls as effects are added", fontsize=10)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def history_table(result: LabResult) -> list[str]:
    """Markdown table of the history (one row per step)."""
    steps = result.steps
    chans = list(steps[0].fit_percent)
    head = (["step", "added", "chosen by"] + [f"fit % {CHANNEL_LABELS.get(c, c)}" for c in chans]
            + ["mean fit %"] + [f"RMS {CHANNEL_LABELS.get(c, c)} ({CHANNEL_UNITS.get(c, '')})"
                                for c in chans]
            + ["chi-square", "chi2/dof", "k", "BIC", "dBIC"])
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    prev = None
    for s in steps:
        dbic = "" if prev is None else f"{s.bic - prev.bic:+.1f}"
        row = ([str(s.index), s.added or "(base model)", s.chosen_by]
               + [f"{s.fit_percent[c]:.1f}" for c in chans] + [f"{s.fit_percent_mean:.1f}"]
               + [f"{s.rmse[c]:.3g}" for c in chans]
               + [f"{s.chi2:.1f}", f"{s.reduced_chi2:.2f}", str(s.k), f"{s.bic:.1f}", dbic])
        lines.append("| " + " | ".join(row) + " |")
        prev = s
    return lines


def parameter_table(result: LabResult) -> list[str]:
    """Markdown table: every fitted parameter per step (value +- standard error)."""
    labels = []
    for s in result.steps:
        for k in s.parameters():
            if k not in labels:
                labels.append(k)
    head = ["parameter", "unit"] + [f"step {s.index}" for s in result.steps]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for lab in labels:
        unit = next(s.parameters()[lab]["unit"] for s in result.steps if lab in s.parameters())
        cells = []
        for s in result.steps:
            p = s.parameters().get(lab)
            cells.append("" if p is None else f"{p['value']:.5g} ± {p['std_error']:.2g}")
        lines.append(f"| {lab} | {unit} | " + " | ".join(cells) + " |")
    return lines


def ranking_table(diag: Diagnosis, n: int = 9) -> list[str]:
    """Markdown table rows of the ``n`` best-ranked candidate effects of a diagnosis."""
    base_fp = _mean(diag.base_fit_percent)
    lines = ["| rank | effect | dBIC | fit % before | fit % after | fitted parameters |",
             "|---|---|---|---|---|---|"]
    for i, c in enumerate(diag.ranked[:n], 1):
        pars = ", ".join(f"{k} = {p['value']:.4g} ± {p['std_error']:.2g} {p['unit']}"
                         for k, p in c.parameters.items())
        after = "" if not math.isfinite(c.fit_percent_mean) else f"{c.fit_percent_mean:.1f}"
        note = pars or c.error or ("screened only (not refitted)"
                                   if getattr(c, "screened_only", False) else "")
        dbic = f"{c.delta_bic:.1f}" if math.isfinite(c.delta_bic) else "n/a"
        lines.append(f"| {i} | {c.name} | {dbic} | {base_fp:.1f} | {after} | {note} |")
    return lines


def diagnosis_json(diag: Diagnosis, extra=None) -> dict:
    """The diagnosis for ``--json``: verdict, ranked list with fit % before/after, base fit %."""
    d = diag.to_dict()
    base_fp = diag.base_fit_percent
    d["base_fit_percent"] = base_fp
    d["base_fit_percent_mean"] = _mean(base_fp)
    for c, cd in zip(diag.ranked, d["ranked"], strict=True):
        cd["fit_percent_before"] = base_fp
        cd["fit_percent_after"] = c.fit_percent
        cd["criterion"] = {"delta_bic": c.delta_bic, "bic": c.bic}
    if extra:
        d.update(extra)
    return _clean(d)


def _clean(o):
    if isinstance(o, dict):
        return {str(k): _clean(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_clean(v) for v in o]
    if isinstance(o, (np.generic,)):
        o = o.item()
    if isinstance(o, np.ndarray):
        return _clean(o.tolist())
    if isinstance(o, float) and not math.isfinite(o):
        return None
    if isinstance(o, Path):
        return str(o)
    return o


def diagnosis_markdown(diag: Diagnosis, images=(), level: int = 2) -> list[str]:
    """The diagnosis as Markdown lines (verdict, ranking, evidence, plots, hints)."""
    h = "#" * level
    lines = [f"{h} Verdict: {diag.verdict}", ""]
    lines += [f"  - {s.strip()}" if s.startswith("  ") else f"- {s}" for s in diag.summary]
    lines += ["", "Criterion: dBIC = (chi2 - chi2_base) / c_hat + (k - k_base) ln n, chi2 "
              "whitened by the sensor noise measured at rest, c_hat = max(1, reduced chi2) x "
              "the residual's correlation time of the richer model (over-dispersion, as QAIC); "
              f"an effect is named when dBIC < -{diag.threshold:g}, its parameters are > 2 "
              "standard errors from off and it improves where the base residual is "
              "(docs/diagnose.md).",
              "", f"{h}# Ranking", ""] + ranking_table(diag) + [""]
    ev = [(c.name, c.evidence) for c in diag.ranked if c.evidence]
    if ev:
        lines += [f"{h}# Evidence", ""]
        for name, e in ev:
            lines += [f"- **{name}**: " + "; ".join(e)]
        lines.append("")
    for img in images:
        lines += [f"![{Path(img).stem}]({Path(img).name})", ""]
    if diag.effect is None:
        lines += [f"{h}# Beyond the library (sparse regression of the residual)", ""]
        if diag.hints:
            lines += [f"- {x.describe()}" for x in diag.hints]
        elif diag.noise_consistent:
            lines.append("Not needed: the residual is consistent with sensor noise.")
        else:
            lines.append("No candidate term explains a significant share of the residual.")
        lines.append("")
    if diag.probe is not None or diag.residual_description is not None:
        lines += [f"{h}# What remains, in physical terms", "",
                  f"Verdict: {diag.verdict_text} ({diag.verdict_kind}).", ""]
        if diag.probe is not None:
            pr = diag.probe
            lines.append(f"- generic probe `{pr['effect']}` (reduced chi-square "
                         f"{pr['reduced_chi2']:.2f}, dBIC {pr['delta_bic']:.1f}): "
                         f"{pr['describes']}; {pr['rule']}")
        if diag.residual_description is not None:
            lines += [f"- {x}" for x in diag.residual_description["text"]]
        lines.append("")
    return lines


def write_diagnosis_report(diag: Diagnosis, out_dir, *, top: int = 2, extra=None,
                           title="Diagnosis") -> dict:
    """``diagnose.md`` + ``diagnose.json`` + before/after overlays of the top candidates
    (a diagnosis from :meth:`Experiment.diagnose`: its ``experiment`` is the calibrated base)."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    exp = diag.experiment
    images = []
    base_cmp = exp.compare()
    for c in [c for c in diag.ranked if c.result is not None][:max(top, 0)]:
        after = compare_models(exp, [c.result])[0]
        images.append(plot_overlay(out_dir / f"diagnose_{c.name}.png", [base_cmp, after],
                                   ["base model (calibrated)", f"with {c.name}"],
                                   f"before/after adding {c.name} (dBIC {c.delta_bic:.1f})"))
    if not images:
        images.append(plot_overlay(out_dir / "diagnose_base.png", [base_cmp],
                                   ["base model (calibrated)"], "calibrated base model"))
    md = [f"# {title}", ""] + diagnosis_markdown(diag, images)
    mp = out_dir / "diagnose.md"
    mp.write_text("\n".join(md))
    jp = out_dir / "diagnose.json"
    jp.write_text(json.dumps(diagnosis_json(diag, extra), indent=1))
    return {"markdown": mp, "json": jp, "images": images}


def lab_markdown(result: LabResult, images: dict, *, title="The lab loop", intro=()) -> list[str]:
    """The lab report: history table, the error-falls plot, overlays, parameters, diagnoses."""
    s0, sf = result.steps[0], result.final
    lines = [f"# {title}", ""] + list(intro)
    lines += ["## Outcome", "",
              f"- effects added: {', '.join(result.added) if result.added else 'none'}",
              f"- stopped because: {result.stop_reason}",
              *[f"- not added (made the model worse): {r.added} at step {r.index}: "
                f"{r.reason}" for r in result.rejected],
              f"- mean fit %: {s0.fit_percent_mean:.1f} -> {sf.fit_percent_mean:.1f}; "
              f"chi-square {s0.chi2:.0f} -> {sf.chi2:.0f} for n = {sf.n} samples "
              f"(reduced {s0.reduced_chi2:.2f} -> {sf.reduced_chi2:.2f}; 1 = noise level)", "",
              "## History: the error falls", ""]
    lines += history_table(result) + [""]
    lines += ["Fit % is MATLAB's `compare` definition; RMS is the root-mean-square of "
              "measured minus model; chi-square is whitened by the sensor noise measured "
              "before the bump (the same for every step); BIC is the diagnosis's criterion, "
              "sum over channels of n ln(RSS / n) + k ln n.", ""]
    if "history" in images:
        lines += [f"![history]({Path(images['history']).name})", ""]
    if "overlay" in images:
        lines += ["## Model vs measurement, first and last step", "",
                  f"![overlay]({Path(images['overlay']).name})", ""]
    lines += ["## Parameters per step", ""] + parameter_table(result) + [""]
    lines += ["## Diagnosis at each step", ""]
    for s in result.steps:
        if s.diagnosis is None:
            continue
        lines += [f"### After step {s.index} ({s.added or 'base model'})", ""]
        lines += diagnosis_markdown(s.diagnosis, level=4)
    return lines


def markdown_to_html(md: str, title: str = "halfcar report") -> str | None:
    """HTML of a Markdown report (None when the ``markdown`` package is not installed)."""
    try:
        import markdown
    except ImportError:
        return None
    body = markdown.markdown(md, extensions=["tables"])
    style = ("body{font-family:sans-serif;max-width:1100px;margin:2em auto;line-height:1.4}"
             "table{border-collapse:collapse;font-size:90%}td,th{border:1px solid #bbb;"
             "padding:2px 6px}img{max-width:100%}")
    return (f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>{title}</title>"
            f"<style>{style}</style></head><body>{body}</body></html>")


def write_lab_report(result: LabResult, out_dir, *, prefix: str = "lab", title="The lab loop",
                     intro=(), extra=None, vehicle_header: str = "",
                     force: bool = False) -> dict:
    """Write ``<prefix>.md`` (+ ``.html``), ``<prefix>.json``, PNGs and ``vehicle.yaml``."""
    from halfcar.io.scenario import write_vehicle_yaml

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    images = {"history": plot_history(out_dir / f"{prefix}_history.png", result)}
    first, last = result.steps[0], result.final
    cmps = compare_models(result.experiment,
                          [first.result] + ([last.result] if last is not first else []))
    labels = ["base model (calibrated)"] + ([f"+ {', '.join(result.added)}"]
                                            if last is not first else [])
    images["overlay"] = plot_overlay(out_dir / f"{prefix}_overlay.png", cmps, labels,
                                     "model vs measurement: first and last step")
    md = "\n".join(lab_markdown(result, images, title=title, intro=intro))
    mp = out_dir / f"{prefix}.md"
    mp.write_text(md)
    html = markdown_to_html(md, title)
    hp = None
    if html is not None:
        hp = out_dir / f"{prefix}.html"
        hp.write_text(html)
    d = result.to_dict()
    if extra:
        d.update(extra)
    jp = out_dir / f"{prefix}.json"
    jp.write_text(json.dumps(_clean(d), indent=1))
    vp = write_vehicle_yaml(
        last.result.vehicle, out_dir / "vehicle.yaml", force=force,
        header=vehicle_header or "calibrated by halfcar lab; effects found: "
        + (", ".join(result.added) or "none"),
        extra={"effects": effects_yaml(last.effects)} if last.effects else None)
    return {"markdown": mp, "html": hp, "json": jp, "vehicle": vp,
            "images": list(images.values())}


__all__ = ["diagnosis_json", "plot_history", "plot_overlay", "write_diagnosis_report",
           "write_lab_report"]
