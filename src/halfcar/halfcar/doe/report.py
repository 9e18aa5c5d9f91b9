"""Markdown + JSON reports of a study, with PNG plots beside them."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pandas as pd

from halfcar.doe import plots
from halfcar.doe.study import StudyResult


def md_table(df: pd.DataFrame, digits: int = 5, index: bool = True) -> str:
    """A Markdown table (no tabulate dependency); floats with ``digits`` significant digits."""
    def cell(v):
        if isinstance(v, (float, np.floating)):
            if not np.isfinite(v):
                return "" if np.isnan(v) else str(v)
            if abs(v) >= 10 ** (digits - 1):
                return f"{v:.0f}"
            return f"{v:.{digits}g}"
        return str(v)

    cols = ([df.index.name or ""] if index else []) + [str(c) for c in df.columns]
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for idx, row in df.iterrows():
        vals = ([str(idx)] if index else []) + [cell(v) for v in row]
        lines.append("| " + " | ".join(vals) + " |")
    return "\n".join(lines)


def _json_default(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, np.bool_):
        return bool(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def _clean(o):
    if isinstance(o, dict):
        return {str(k): _clean(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_clean(v) for v in o]
    if isinstance(o, (float, np.floating)) and not math.isfinite(float(o)):
        return None
    return o


def write_json(path: Path, data: dict) -> Path:
    """Write ``data`` to ``path`` as indented JSON (numpy values converted); return ``path``."""
    path.write_text(json.dumps(_clean(json.loads(json.dumps(data, default=_json_default))),
                               indent=1))
    return path


def study_markdown(res: StudyResult, out: Path, prefix: str = "", plot: bool = True,
                   heading: str = "##") -> list[str]:
    """Markdown lines for one study; plots are written into ``out`` as PNGs."""
    cfg = res.config
    h = heading
    L = [f"{h} Set-up", "",
         "- factors: " + ", ".join(f"{f.name} {f.low:.6g}..{f.high:.6g} {f.unit}"
                                    for f in res.space.factors),
         f"- design: {cfg.design}" + (f", {cfg.levels} levels" if cfg.design == "full" else
                                       f" ({cfg.ccd_kind})" if cfg.design == "ccd" else "")
         + f", {cfg.centre_points} extra centre points, {len(res.design)} runs",
         "- scenarios: " + ", ".join(s.name for s in cfg.scenarios)
         + (f" (aggregate: {cfg.aggregate} desirability)" if len(cfg.scenarios) > 1 else ""),
         f"- model: {cfg.model} in coded units; simulator rate {cfg.rate:g} Hz"
         + (f"; noise {cfg.noise:g} (relative sd) added to responses" if cfg.noise else ""),
         "- goals: " + "; ".join(f"{g.response}: {g.goal}" for g in res.desirability[0].items),
         ""]
    for s, sc in enumerate(cfg.scenarios):
        L += [f"{h} Regression, {sc.name}", ""]
        summ = pd.DataFrame([{"response": r, "S": f.s, "R2 %": 100 * f.r2,
                              "R2(adj) %": 100 * f.r2_adj, "R2(pred) %": 100 * f.r2_pred,
                              "lack-of-fit": (f"F={f.lack_of_fit.f:.3g}, "
                                              f"P={f.lack_of_fit.p:.3g}"
                                              if f.lack_of_fit.testable
                                              else "not testable: " + f.lack_of_fit.reason)}
                             for r, f in res.fits[s].items()]).set_index("response")
        L += [md_table(summ, 5), "",
              "Coefficients and sums of squares are in the SI unit of each response "
              "(peak_pitch in rad), factors in coded units (-1..+1).", ""]
        for g in cfg.goals:
            f = res.fits[s][g.response]
            L += [f"Coded coefficients, {g.response}:", "", md_table(f.table, 4), "",
                  f"ANOVA, {g.response}:", "",
                  md_table(f.anova.set_index("Source"), 4), ""]
        if plot:
            tab = {g.response: res.table[:, s, list(cfg.responses).index(g.response)]
                   for g in cfg.goals}
            name = f"{prefix}main_effects_{s}.png"
            plots.main_effects(out / name, res.design, res.space.to_natural(res.design), tab,
                               res.space.names, f"Main effects, {sc.name}")
            L += [f"![main effects]({name})", ""]
            inames = [f"{prefix}interactions_{s}_{g.response}.png" for g in cfg.goals]
            plots.interactions_many([out / n for n in inames], res.design,
                                    [tab[g.response] for g in cfg.goals], res.space.names,
                                    [g.response for g in cfg.goals],
                                    natural=res.space.to_natural(res.design))
            for g, iname in zip(cfg.goals, inames, strict=True):
                L += [f"![interactions {g.response}]({iname})", ""]
    L += [f"{h} Optimum and confirmation", ""]
    for s, sc in enumerate(cfg.scenarios):
        L += [f"Confirmation runs, {sc.name} (Table 4 layout):", "",
              md_table(res.confirmation[s], 6), ""]
    L += [f"- surrogate optimum (composite D = {res.surrogate.D:.4f}, predicted): "
          + ", ".join(f"{k} = {v:.6g}" for k, v in res.recommended.items())]
    if res.direct is not None:
        nat = res.space.to_natural(res.direct.coded)[0]
        L += [f"- direct optimum on the simulator (D = {res.direct.D:.4f}, "
              f"{res.direct.evaluations} simulated runs): "
              + ", ".join(f"{k} = {v:.6g}" for k, v in zip(res.space.names, nat, strict=False))]
    L += [""] + [f"> warning: {w}" for w in res.warnings] + [""]
    return L


def write_study_report(res: StudyResult, out: Path, title: str = "halfcar DOE report",
                       extra: list[str] | None = None, plot: bool = True,
                       notes: list[str] | None = None) -> tuple[Path, Path]:
    """Write ``report.md`` (+ PNGs) and ``report.json`` into ``out``.

    ``notes`` go under the title (e.g. where the base vehicle came from), ``extra``
    sections at the end.
    """
    out.mkdir(parents=True, exist_ok=True)
    head = [f"# {title}", ""] + ([f"> {n}" for n in notes] + [""] if notes else [])
    lines = head + study_markdown(res, out, plot=plot) + (extra or [])
    md = out / "report.md"
    md.write_text("\n".join(lines) + "\n")
    js = write_json(out / "report.json", res.to_dict())
    return md, js
