"""A fleet of drives: calibrate and diagnose each, one table, and what the fleet shows.

Each drive is one task (:class:`DriveTask`: the bag's path, the scenario's path, the car and
the date; never arrays), run by an executor (:mod:`halfcar.common.executor`: in this process or on
a Dask cluster), so a worker holds one drive at a time and every executor gives the serial
numbers. :func:`process_drive` does for one bag what ``halfcar diagnose BAG --scenario S``
does (the same calls: :meth:`halfcar.loop.experiment.Experiment.diagnose` on the drive with its
measured speed) and returns one flat row: the calibrated parameters with their standard
errors, the fit % per channel, the verdict and the fitted magnitudes of the effect named.
:func:`fleet_summary` reads the table: drives whose calibration is far from the fleet's
(robust z-score), and coefficients drifting over time on one car (a linear trend with its
p-value).

A manifest (YAML or CSV) lists the drives with their car, date and scenario
(:func:`read_manifest`; docs/scale.md).
"""

from __future__ import annotations

import csv
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from halfcar.vehicle.params import PARAM_NAMES

#: |robust z| (0.6745 (x - median) / MAD) above which a drive's value is an outlier
#: (Iglewicz & Hoaglin's 3.5).
OUTLIER_Z = 3.5
#: Fewest drives for the outlier test (a median and a MAD of fewer say little).
MIN_OUTLIER_DRIVES = 5
#: p-value of a car's linear trend below which a coefficient is drifting.
DRIFT_P = 0.01
#: Fewest drives of one car for a trend; below :data:`TRUSTED_TREND_DRIVES` it is low trust.
MIN_TREND_DRIVES = 3
TRUSTED_TREND_DRIVES = 6
#: Columns of every row, in this order (the calibrated parameters and effect magnitudes
#: follow, by name).
BASE_COLUMNS = ("drive", "car", "bag", "scenario", "time", "time_source", "status", "error",
                "verdict", "delta_bic", "top_candidate", "top_delta_bic", "fit_percent_mean",
                "reduced_chi2", "noise_consistent", "converged", "n_samples", "worker_s")


@dataclass(frozen=True)
class DriveTask:
    """One drive of a fleet: where it is and what is known about it (small: it is what an
    executor sends to a worker).

    Attributes
    ----------
    bag : the rosbag2 folder (a path the workers can read).
    scenario : the scenario YAML (docs/scenario.md).
    car : the car's name (drift is looked for per car).
    time : when it was driven (s since the epoch, UTC); None: the bag's first stamp.
    name : the drive's name in the table (default: the bag folder's name).
    candidates : effects to try (None: the library; ``()``: none, a calibration only).
    topic : IMU topic (None: the scenario's ``imu.topic``).
    constant_speed : ignore the bag's speed topic.
    """

    bag: str
    scenario: str
    car: str = ""
    time: float | None = None
    name: str = ""
    candidates: tuple | None = None
    topic: str | None = None
    constant_speed: bool = False


def process_drive(task: DriveTask) -> dict:
    """Calibrate and diagnose one drive; one flat row (an error is a row too).

    Parameters
    ----------
    task : the drive.

    Returns
    -------
    dict : :data:`BASE_COLUMNS` plus, per calibrated parameter ``p``, ``p`` and ``p_se``
        (SI; per-drive nuisances without their ``[0]``), ``fit_percent.<channel>``, and for
        the effect named by the verdict ``<effect>.<param>`` with ``<effect>.<param>_se``.
        ``status`` is ``"ok"`` or ``"error"`` (then ``error`` holds the one-line reason).
    """
    start = time.process_time()
    bag = Path(task.bag)
    row = {"drive": task.name or bag.name, "car": task.car, "bag": str(task.bag),
           "scenario": str(task.scenario), "time": task.time,
           "time_source": "manifest" if task.time is not None else "bag"}
    try:
        row.update(_diagnose_row(task, bag, row))
        row["status"], row["error"] = "ok", ""
    except (ValueError, OSError, LookupError, RuntimeError, np.linalg.LinAlgError) as exc:
        # One drive's fault (unreadable bag, no bump found...) is its row; the fleet goes on.
        row.update(status="error", error=f"{type(exc).__name__}: {exc}".splitlines()[0],
                   verdict="error")
    row["worker_s"] = time.process_time() - start
    return row


def _diagnose_row(task: DriveTask, bag: Path, row: dict) -> dict:
    from halfcar.calibration.measured_drive import drive_from_imu, require_finite, with_bag_speed
    from halfcar.effects.loader import build_effects
    from halfcar.io.bag_read import read_imu
    from halfcar.io.scenario import load_scenario
    from halfcar.loop.experiment import Experiment

    scenario = load_scenario(Path(task.scenario))
    effects = build_effects(scenario)
    if not bag.exists():
        raise FileNotFoundError(f"bag not found: {bag}")
    imu = read_imu(bag, topic=task.topic or scenario.imu.topic)
    if len(imu) == 0:
        raise ValueError(f"{bag}: the IMU topic has no messages")
    require_finite(bag, imu)
    if task.time is None:
        row["time"] = float(imu.meta.get("time_offset_ns", 0)) / 1e9 + float(imu.t[0])
    drive = drive_from_imu(imu, scenario.speed, name=row["drive"])
    if not task.constant_speed:
        drive = with_bag_speed(drive, bag, imu)
    # As `halfcar diagnose BAG`: the scenario's effects are in the model, not candidates.
    active = {e.name for e in effects}
    cands = None if task.candidates is None else [c for c in task.candidates
                                                  if c not in active]
    exp = Experiment.from_scenario(drive, scenario, effects=effects)
    diag = exp.diagnose(candidates=cands)
    out = {"verdict": diag.verdict, "fit_percent_mean": _mean(diag.base_fit_percent),
           "reduced_chi2": float(diag.reduced_chi2),
           "noise_consistent": bool(diag.noise_consistent),
           "converged": bool(diag.base.converged), "n_samples": int(diag.n)}
    for p in diag.base.to_dict()["parameters"]:
        name = p["name"].removesuffix("[0]")
        out[name], out[f"{name}_se"] = p["value"], p["std_error"]
    for ch, v in diag.base_fit_percent.items():
        out[f"fit_percent.{ch}"] = float(v)
    top = diag.top
    out["top_candidate"] = top.name if top is not None else ""
    out["top_delta_bic"] = float(top.delta_bic) if top is not None else math.nan
    out["delta_bic"] = out["top_delta_bic"] if diag.verdict != "none" else math.nan
    if diag.verdict != "none":
        for k, p in top.parameters.items():
            out[f"{top.name}.{k}"] = float(p["value"])
            out[f"{top.name}.{k}_se"] = float(p.get("std_error", math.nan))
    return out


def _mean(d: dict) -> float:
    return float(np.mean(list(d.values()))) if d else math.nan


def run_batch(tasks: Sequence[DriveTask], executor=None,
              progress: Callable[[int, int, dict], None] | None = None):
    """Every drive through :func:`process_drive` on ``executor``; the table, in task order.

    Parameters
    ----------
    tasks : the drives.
    executor : :mod:`halfcar.common.executor` executor (None: serial, in this process).
    progress : ``progress(done, total, row)`` as each drive finishes.

    Returns
    -------
    pandas.DataFrame : one row per task (columns: :func:`table_columns`).
    """
    from halfcar.common.executor import SerialExecutor

    tasks = list(tasks)
    ex = SerialExecutor() if executor is None else executor
    rows = [None] * len(tasks)
    for done, (i, row) in enumerate(ex.as_completed(process_drive, tasks), 1):
        rows[i] = row
        if progress is not None:
            progress(done, len(tasks), row)
    return rows_to_table(rows)


def rows_to_table(rows: Sequence[dict]):
    """The rows as one DataFrame with the columns in a fixed order (missing: NaN)."""
    import pandas as pd

    df = pd.DataFrame(list(rows))
    df = df.reindex(columns=table_columns(df.columns))
    # Missing on a failed drive's row: nullable types, so a column's type is that of its values.
    for c, kind in (("noise_consistent", "boolean"), ("converged", "boolean"),
                    ("n_samples", "Int64")):
        df[c] = df[c].astype(kind)
    return df


def table_columns(columns) -> list:
    """:data:`BASE_COLUMNS`, then the Table 3 parameters, the other calibrated terms, the
    fit % per channel and the effect magnitudes (each with its ``_se`` beside it)."""
    have = [c for c in columns if c not in BASE_COLUMNS]
    values = [c for c in have if not c.endswith("_se")]

    def key(c):
        group = (0 if c in PARAM_NAMES else 2 if c.startswith("fit_percent.")
                 else 3 if "." in c else 1)
        return group, PARAM_NAMES.index(c) if c in PARAM_NAMES else 0, c

    out = list(BASE_COLUMNS)
    for c in sorted(values, key=key):
        out.append(c)
        if f"{c}_se" in have:
            out.append(f"{c}_se")
    out += [c for c in have if c not in out]
    return out


def write_table(table, path: Path) -> None:
    """The table as Parquet (pyarrow), its rows in task order."""
    table.to_parquet(path, engine="pyarrow", index=False)


# -- manifests ----------------------------------------------------------------------------

def read_manifest(path: Path, *, scenario: Path | None = None, **task_options) -> list:
    """The drives a fleet manifest lists, as :class:`DriveTask` (paths relative to it).

    YAML: ``{scenario: S.yaml, car: NAME, drives: [{bag:, car:, date:, scenario:, name:}]}``
    (``scenario`` / ``car`` at the top are the defaults); CSV: a header with ``bag`` and any
    of ``car``, ``date``, ``scenario``, ``name``. ``date`` is ISO 8601 (UTC unless it says);
    without it the bag's first stamp dates the drive.

    Parameters
    ----------
    path : the manifest.
    scenario : the scenario of drives that name none (``--scenario``).
    task_options : further :class:`DriveTask` fields for every drive.

    Raises
    ------
    ValueError : a bad manifest; the message names the entry and the field.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"manifest not found: {path}")
    if path.suffix.lower() == ".csv":
        with path.open(newline="") as f:
            entries = [{k.strip(): (v or "").strip() for k, v in r.items() if k}
                       for r in csv.DictReader(f)]
        defaults = {}
    elif path.suffix.lower() in (".yaml", ".yml"):
        import yaml

        try:
            doc = yaml.safe_load(path.read_text())
        except yaml.YAMLError as exc:
            raise ValueError(f"{path}: not valid YAML ({exc})".splitlines()[0]) from None
        if isinstance(doc, list):
            doc = {"drives": doc}
        if not isinstance(doc, dict) or not isinstance(doc.get("drives"), list):
            raise ValueError(f"{path}: a manifest needs a list 'drives' (of {{bag: ...}})")
        entries = doc["drives"]
        defaults = {k: doc[k] for k in ("scenario", "car") if doc.get(k) not in (None, "")}
    else:
        raise ValueError(f"{path}: a manifest is .yaml, .yml or .csv; got {path.suffix!r}")
    if not entries:
        raise ValueError(f"{path}: the manifest lists no drive")
    base = path.parent
    tasks = []
    for i, e in enumerate(entries):
        where = f"{path}: drive {i}"
        if isinstance(e, str):
            e = {"bag": e}
        if not isinstance(e, dict):
            raise ValueError(f"{where}: expected a mapping with 'bag'; got {e!r}")
        unknown = set(e) - {"bag", "car", "date", "scenario", "name"}
        if unknown:
            raise ValueError(f"{where}: unknown field(s) {sorted(unknown)}; known: bag, car, "
                             "date, scenario, name")
        if not e.get("bag"):
            raise ValueError(f"{where}: 'bag' is missing")
        scen = e.get("scenario") or defaults.get("scenario")
        scen = (base / str(scen)) if scen else scenario
        if scen is None:
            raise ValueError(f"{where}: no scenario (give 'scenario' in the manifest or "
                             "--scenario)")
        tasks.append(DriveTask(bag=str(base / str(e["bag"])), scenario=str(scen),
                               car=str(e.get("car") or defaults.get("car", "")),
                               time=parse_date(e.get("date"), f"{where}: date"),
                               name=str(e.get("name") or ""), **task_options))
    return tasks


def parse_date(value, what: str = "date") -> float | None:
    """An ISO 8601 date or time (naive: UTC) as seconds since the epoch; None for empty."""
    if value in (None, ""):
        return None
    import datetime as dt

    if isinstance(value, dt.date) and not isinstance(value, dt.datetime):
        value = dt.datetime(value.year, value.month, value.day)
    try:
        t = value if isinstance(value, dt.datetime) else dt.datetime.fromisoformat(str(value))
    except ValueError:
        raise ValueError(f"{what}: not an ISO 8601 date/time: {value!r}") from None
    if t.tzinfo is None:
        t = t.replace(tzinfo=dt.UTC)
    return t.timestamp()


# -- what the fleet shows -----------------------------------------------------------------

@dataclass
class FleetSummary:
    """What a batch table shows about the fleet (:func:`fleet_summary`).

    Attributes
    ----------
    n_drives, n_ok : drives in the table and drives processed without error.
    verdicts : verdict -> number of drives.
    errors : ``(drive, error)`` of the drives that failed.
    outliers : rows ``drive, car, column, value, median, robust_z``.
    trends : rows ``car, parameter, n, span_days, slope_per_day, change_pct, p_value,
        drifting, trust`` (one per car and Table 3 parameter with enough drives;
        ``change_pct``: the trend's change over the span, % of its value at the first drive).
    lines : the summary in words.
    """

    n_drives: int
    n_ok: int
    verdicts: dict
    errors: list
    outliers: object
    trends: object
    lines: list = field(default_factory=list)

    def to_markdown(self) -> str:
        """The summary as Markdown: its lines, then outlier and per-car trend tables."""
        from halfcar.doe.report import md_table

        L = ["# Fleet summary", ""] + [f"- {s}" for s in self.lines] + [""]
        if len(self.outliers):
            L += ["## Outliers", "", md_table(self.outliers, 5, index=False), ""]
        if len(self.trends):
            L += ["## Trends per car", "", md_table(self.trends, 4, index=False), ""]
        return "\n".join(L) + "\n"


def fleet_summary(table, *, z: float = OUTLIER_Z, p: float = DRIFT_P) -> FleetSummary:
    """Outlying drives and drifting coefficients of a batch table.

    Outliers: per calibrated Table 3 parameter and the mean fit %, the drives whose robust
    z-score ``0.6745 (x - median) / MAD`` exceeds ``z`` among the drives of their car (or,
    for cars of fewer than :data:`MIN_OUTLIER_DRIVES` drives, among all such drives).
    Drift: per car and Table 3 parameter, the least-squares line of the value against the
    drive's date
    (``scipy.stats.linregress``); drifting when its p-value is below ``p``; low trust with
    fewer than :data:`TRUSTED_TREND_DRIVES` drives.

    Parameters
    ----------
    table : a :func:`run_batch` table (not altered).
    z, p : the thresholds above.

    Returns
    -------
    FleetSummary
    """
    import pandas as pd
    from scipy import stats

    ok = table[table["status"] == "ok"]
    params = [c for c in PARAM_NAMES if c in ok.columns and ok[c].notna().any()]
    verdicts = {str(k): int(v) for k, v in table["verdict"].value_counts().items()}
    errors = [(str(r.drive), str(r.error)) for r in table[table["status"] != "ok"].itertuples()]
    out_rows = []
    for group in _outlier_groups(ok):
        for col in [*params, "fit_percent_mean"]:
            x = group[col].astype(float)
            med = float(x.median())
            mad = float((x - med).abs().median())
            if not mad > 0:
                continue
            rz = 0.6745 * (x - med) / mad
            for i in rz.index[rz.abs() > z]:
                out_rows.append({"drive": ok.at[i, "drive"], "car": ok.at[i, "car"],
                                 "column": col, "value": float(x[i]), "median": med,
                                 "robust_z": float(rz[i])})
    trend_rows = []
    for car, g in ok.groupby("car", sort=True):
        g = g[g["time"].notna()]
        if len(g) < MIN_TREND_DRIVES:
            continue
        days = (g["time"].astype(float) - float(g["time"].min())) / 86400.0
        span = float(days.max())
        if not span > 0:
            continue
        for col in params:
            y = g[col].astype(float)
            if y.nunique() < 2:
                continue
            fit = stats.linregress(days.to_numpy(), y.to_numpy())
            first = float(fit.intercept)  # the trend's value at the car's first drive
            trend_rows.append({
                "car": car, "parameter": col, "n": len(g), "span_days": span,
                "slope_per_day": float(fit.slope),
                "change_pct": 100.0 * float(fit.slope) * span / first if first else math.nan,
                "p_value": float(fit.pvalue), "drifting": bool(fit.pvalue < p),
                "trust": "ok" if len(g) >= TRUSTED_TREND_DRIVES else "low"})
    outliers = pd.DataFrame(out_rows, columns=["drive", "car", "column", "value", "median",
                                               "robust_z"])
    trends = pd.DataFrame(trend_rows, columns=["car", "parameter", "n", "span_days",
                                               "slope_per_day", "change_pct", "p_value",
                                               "drifting", "trust"])
    s = FleetSummary(len(table), len(ok), verdicts, errors, outliers, trends)
    s.lines = _summary_lines(s, ok, z, p)
    return s


def _outlier_groups(ok) -> list:
    """The drives each drive is judged against: its own car's (a car with at least
    :data:`MIN_OUTLIER_DRIVES` drives: a drifting car's late drives are its trend, not
    outliers), else the pool of the drives of such smaller cars (when that is large
    enough)."""
    groups, pool = [], []
    for _, g in ok.groupby("car", sort=True):
        (groups if len(g) >= MIN_OUTLIER_DRIVES else pool).append(g)
    if pool and sum(len(g) for g in pool) >= MIN_OUTLIER_DRIVES:
        import pandas as pd

        groups.append(pd.concat(pool))
    return groups


def _summary_lines(s: FleetSummary, ok, z: float, p: float) -> list:
    cars = sorted({str(c) for c in ok["car"]}) if len(ok) else []
    L = [f"{s.n_ok} of {s.n_drives} drives calibrated and diagnosed"
         + (f" ({len(cars)} car(s))" if cars and cars != [""] else "")]
    if len(ok):
        L.append(f"mean fit % over the fleet {ok['fit_percent_mean'].mean():.1f} "
                 f"(lowest {ok['fit_percent_mean'].min():.1f} on "
                 f"{ok.loc[ok['fit_percent_mean'].idxmin(), 'drive']})")
    L.append("verdicts: " + ", ".join(f"{k} {v}" for k, v in sorted(s.verdicts.items())))
    for drive, err in s.errors:
        L.append(f"failed: {drive}: {err}")
    if not _outlier_groups(ok):
        L.append(f"outliers: not looked for (fewer than {MIN_OUTLIER_DRIVES} drives)")
    elif not len(s.outliers):
        L.append(f"outliers: none (|robust z| <= {z:g} on every calibrated coefficient)")
    else:
        for r in s.outliers.itertuples():
            L.append(f"outlier: {r.drive} ({r.car or 'no car'}) {r.column} = {r.value:.5g} "
                     f"against the fleet's median {r.median:.5g} (robust z {r.robust_z:+.1f})")
    drifting = s.trends[s.trends["drifting"]] if len(s.trends) else s.trends
    if not len(s.trends):
        L.append(f"drift: not looked for (no car with {MIN_TREND_DRIVES} dated drives)")
    elif not len(drifting):
        L.append(f"drift: none (no trend with p < {p:g})")
    for r in drifting.itertuples():
        L.append(f"drifting: {r.car} {r.parameter} {r.change_pct:+.1f} % over "
                 f"{r.span_days:.0f} days ({r.n} drives, p = {r.p_value:.2g})"
                 + ("; low trust: few drives" if r.trust == "low" else ""))
    return L


__all__ = ["BASE_COLUMNS", "DriveTask", "FleetSummary", "fleet_summary", "parse_date",
           "process_drive", "read_manifest", "rows_to_table", "run_batch", "table_columns",
           "write_table"]
