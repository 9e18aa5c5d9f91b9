"""Shared parsing for the phone importers: text tables, header units, time bases.

One place for what every app's CSV needs: the separator (``,``, ``;`` or tab,
sniffed on the header line), decimal commas, a title line above the header,
text encodings (UTF-8, else Windows-1252), units written in the header
(``X (m/s^2)``, ``ACCELEROMETER Z (m/s²)``, ``accelerometerAccelerationX(G)``,
``LOCATION Speed ( Kmh)``) and time bases (epoch nanoseconds, seconds,
milliseconds, datetime text). Every error is a :class:`FormatError` naming the
file, the row (a line of the file; the header line of a plain CSV is row 1)
and the column.
"""

from __future__ import annotations

import csv
import io
import math
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

#: Standard gravity (m/s^2) for accelerations logged in g (SensorLog, raw Core Motion).
STANDARD_GRAVITY = 9.80665


class FormatError(ValueError):
    """A phone log that does not parse; the message names the file, row and column."""


def where(file, row=None, column=None) -> str:
    """``file, row 7, column 'x'`` (rows are lines of the file; the header is row 1)."""
    s = str(file)
    if row is not None:
        s += f", row {row}"
    if column is not None:
        s += f", column {column!r}"
    return s


# -- units ------------------------------------------------------------------------------------
def _u(s: str) -> str:
    """Unit spelling normalised: case, spaces, '^', the UTF-8-read-as-Latin-1 'Â²'."""
    s = s.replace("Â", "").replace("²", "2").replace("^", "").replace(" ", "")
    return s.replace("sec", "s").lower()


#: ``quantity: {normalised unit: factor to SI}``.
UNITS = {
    "acceleration": {"m/s2": 1.0, "ms-2": 1.0, "m/ss": 1.0, "g": STANDARD_GRAVITY},
    "angular_velocity": {"rad/s": 1.0, "deg/s": math.pi / 180, "°/s": math.pi / 180,
                         "dps": math.pi / 180},
    "speed": {"m/s": 1.0, "km/h": 1 / 3.6, "kmh": 1 / 3.6, "kph": 1 / 3.6,
              "mph": 0.44704, "knots": 1852 / 3600, "kn": 1852 / 3600},
    "time": {"s": 1.0, "ms": 1e-3, "us": 1e-6, "µs": 1e-6, "ns": 1e-9},
    "angle": {"°": 1.0, "deg": 1.0, "wgs84": 1.0},
    "length": {"m": 1.0, "km": 1e3, "ft": 0.3048},
}

_UNIT_RE = re.compile(r"^(?P<name>.*?)\s*[(\[]\s*(?P<unit>[^()\[\]]*?)\s*[)\]]\s*$")


@dataclass(frozen=True)
class Header:
    """A column name split into its label and unit: ``"X (m/s^2)"`` -> ``("X", "m/s^2")``."""

    column: str
    label: str
    unit: str | None

    @property
    def key(self) -> str:
        """The label lower-cased without spaces, ``_`` or ``:`` (for matching)."""
        return re.sub(r"[\s_:]+", "", self.label.lower())


def parse_header(column: str) -> Header:
    """Split a header cell into label and unit (in round or square brackets at its end)."""
    c = str(column).strip()
    m = _UNIT_RE.match(c)
    if m:
        return Header(column, m.group("name").strip(), m.group("unit").strip())
    return Header(column, c, None)


def unit_factor(unit: str | None, quantity: str, *, source="?", column=None,
                default: str | None = None) -> float:
    """Factor from ``unit`` to SI for ``quantity``; an unknown unit names the column."""
    if unit is None or not unit.strip():
        if default is None:
            raise FormatError(f"{where(source, 1, column)}: no unit in the header; expected "
                              f"one of {', '.join(UNITS[quantity])}")
        unit = default
    table = UNITS[quantity]
    f = table.get(_u(unit))
    if f is None:
        raise FormatError(f"{where(source, 1, column)}: unit {unit!r} is not a known "
                          f"{quantity.replace('_', ' ')} unit ({', '.join(table)})")
    return f


# -- text tables ------------------------------------------------------------------------------
def decode(data: bytes, src: str) -> tuple[str, str]:
    """Bytes to text: UTF-8 (with or without BOM), else Windows-1252. Returns (text, encoding)."""
    try:
        return data.decode("utf-8-sig"), "utf-8"
    except UnicodeDecodeError:
        pass
    try:
        return data.decode("cp1252"), "cp1252"
    except UnicodeDecodeError as exc:
        raise FormatError(f"{src}: neither UTF-8 nor Windows-1252 text ({exc})") from None


def _split_count(line: str, sep: str) -> int:
    try:
        return len(next(csv.reader([line], delimiter=sep)))
    except (csv.Error, StopIteration):
        return 0


def sniff_separator(line: str) -> str:
    """The separator of a header line: the one of ``;``, tab, ``,``, ``|`` that splits it
    most (ties: in that order)."""
    seps = (";", "\t", ",", "|")
    counts = {sep: _split_count(line, sep) for sep in seps}
    best = max(counts.values())
    if best <= 1:
        return ","
    return next(sep for sep in seps if counts[sep] == best)


def read_table(path, text: str | None = None, *, name: str | None = None, header=None):
    """Read a delimited text table (separator and decimal comma sniffed).

    Parameters
    ----------
    path : the file (or None with ``text``).
    text : the file's text, when it came from a zip.
    name : the source name used in messages (default ``str(path)``).
    header : a regex; the header is the first of the first 20 lines that it
        matches (for apps that write title lines above the header).
        Default: the first line.

    Returns ``(DataFrame, source name)``: numeric columns parsed as numbers, others
    as text (:func:`numeric_column` names the first bad cell). The frame's index is the row
    (line) number of each record in the file; blank lines are dropped.
    ``df.attrs`` holds ``source``, ``sep``, ``decimal_comma`` and ``encoding``.
    """
    import pandas as pd

    src = name or str(path)
    encoding = "utf-8"
    if text is None:
        try:
            data = Path(path).read_bytes()
        except IsADirectoryError:
            raise FormatError(f"{src}: a folder, not a file") from None
        text, encoding = decode(data, src)
    text = text.lstrip("\ufeff")
    if not text.strip():
        raise FormatError(f"{src}: the file is empty")
    lines = text.splitlines()
    skip = 0
    if header is not None:
        pat = re.compile(header, re.I)
        hit = [i for i, ln in enumerate(lines[:20]) if pat.search(ln)]
        if not hit:
            raise FormatError(f"{src}: no header line matching {header!r} in the first 20 lines")
        skip = hit[0]
    while skip < len(lines) and not lines[skip].strip():
        skip += 1
    if skip >= len(lines):
        raise FormatError(f"{src}: no header row")
    sep = sniff_separator(lines[skip])
    comma = sep != "," and _decimal_comma_in(lines[skip + 1:skip + 51], sep)
    try:
        # numbers are parsed by pandas' C parser (fast); only the cells listed in NA are
        # empty, so "NA", "-", "null" stay text and are reported by numeric_column
        df = pd.read_csv(io.StringIO(text), sep=sep, keep_default_na=False, na_values=NA,
                         decimal="," if comma else ".", skipinitialspace=True, skiprows=skip,
                         skip_blank_lines=False, engine="c")
    except pd.errors.ParserError as exc:
        m = re.search(r"line (\d+)", str(exc))
        row = int(m.group(1)) + skip if m else None
        raise FormatError(f"{where(src, row)}: malformed row ({exc})") from None
    except pd.errors.EmptyDataError:
        raise FormatError(f"{src}: no header row") from None
    df.columns = [str(c).strip().strip('"').strip() for c in df.columns]
    df.index = df.index + skip + 2  # line numbers: header at skip + 1
    if len(df.columns) and df.iloc[:, -1].isna().any():  # a short row ends empty
        _check_short_rows(lines, skip, sep, len(df.columns), src)
    blank = df.isna().all(axis=1) if len(df.columns) else np.zeros(len(df), bool)
    df = df[~np.asarray(blank)]
    df.attrs.update(source=src, sep=sep, encoding=encoding, decimal_comma=comma)
    return df, src


#: Cells read as empty (NaN); anything else that is not a number is an error.
NA = ["", "NaN", "nan", "-nan", "NAN"]
_DECIMAL_COMMA = re.compile(r"[-+]?\d*,\d+(?:[eE][-+]?\d+)?")


def _check_short_rows(lines, skip, sep, ncols, src):
    """pandas fills a row with too few fields silently: name the first one."""
    for k in range(skip + 1, len(lines)):
        line = lines[k]
        if not line.strip():
            continue
        n = line.count(sep) + 1 if '"' not in line else _split_count(line, sep)
        if n < ncols:
            raise FormatError(f"{where(src, k + 1)}: malformed row: {n} fields, the header has "
                              f"{ncols}")


def _decimal_comma_in(lines, sep) -> bool:
    for line in lines:
        for cell in next(csv.reader([line], delimiter=sep), []):
            if _DECIMAL_COMMA.fullmatch(cell.strip()):
                return True
    return False


def numeric_column(df, column: str, *, allow_empty: bool = True) -> np.ndarray:
    """A column as floats; the first non-numeric cell raises a FormatError with its row."""
    import pandas as pd

    col = df[column]
    if col.dtype.kind in "fiub":  # parsed by the C parser: numbers, NaN where empty
        vals = col.to_numpy(dtype=float)
        if not allow_empty and np.isnan(vals).any():
            i = int(np.flatnonzero(np.isnan(vals))[0])
            raise FormatError(f"{where(df.attrs.get('source', '?'), df.index[i], column)}: "
                              "empty value")
        return vals
    raw = col.astype(str).str.strip()
    if df.attrs.get("decimal_comma"):
        raw = raw.str.replace(",", ".", regex=False)
    vals = pd.to_numeric(raw.where(raw != "", "nan"), errors="coerce").to_numpy(dtype=float)
    bad = np.isnan(vals) & ~raw.str.lower().isin(["", "nan", "-nan"]).to_numpy()
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise FormatError(f"{where(df.attrs.get('source', '?'), df.index[i], column)}: "
                          f"{raw.iloc[i]!r} is not a number")
    if not allow_empty and np.isnan(vals).any():
        i = int(np.flatnonzero(np.isnan(vals))[0])
        raise FormatError(f"{where(df.attrs.get('source', '?'), df.index[i], column)}: "
                          "empty value")
    return vals


def rows_of(df) -> np.ndarray:
    """File row numbers of the frame's records."""
    return np.asarray(df.index, dtype=np.int64)


def header_list(df) -> str:
    return ", ".join(repr(c) for c in df.columns) or "nothing"


# -- time bases -------------------------------------------------------------------------------
def epoch_ns_column(df, column) -> np.ndarray:
    """Exact integer nanoseconds (float parsing would lose them at epoch magnitudes)."""
    col = df[column]
    if col.dtype.kind in "iu":
        return col.to_numpy(dtype=np.int64)
    if col.dtype.kind == "f" and col.isna().any():  # an empty cell made the column float
        i = int(np.flatnonzero(col.isna().to_numpy())[0])
        raise FormatError(f"{where(df.attrs['source'], df.index[i], column)}: empty time")
    raw = col.astype(str).str.strip()
    if raw.str.fullmatch(r"[-+]?\d+").all():
        try:
            return raw.astype(np.int64).to_numpy()
        except (OverflowError, ValueError):
            pass
    out = np.empty(len(df), dtype=np.int64)
    for i, v in enumerate(raw):
        try:
            out[i] = int(v)
        except ValueError:
            try:
                f = float(v.replace(",", ".") if df.attrs.get("decimal_comma") else v)
            except ValueError:
                f = float("nan")
            if not np.isfinite(f):
                raise FormatError(f"{where(df.attrs['source'], df.index[i], column)}: {v!r} is "
                                  "not a time in nanoseconds") from None
            out[i] = int(round(f))
    return out


def seconds_to_ns_column(df, column, scale: float = 1.0) -> np.ndarray:
    """A column of times in ``scale`` seconds (e.g. 1e-3 for ms) as int64 ns; no empty cells."""
    v = numeric_column(df, column, allow_empty=False)
    return np.rint(v * (scale * 1e9)).astype(np.int64)


def datetime_ns_column(df, column, fmt: str | None = None) -> np.ndarray:
    """Datetime text to epoch ns. Text with a zone is converted to UTC; text without one
    is taken as UTC (no zone shift: the phone's local time, as logged)."""
    import pandas as pd

    raw = df[column].astype(str).str.strip()
    src = df.attrs["source"]
    try:
        vals = pd.to_datetime(raw, format=fmt or "mixed", utc=True, errors="coerce")
    except (ValueError, TypeError):
        vals = pd.Series(pd.NaT, index=raw.index)
    if vals.isna().any():
        i = int(np.flatnonzero(vals.isna().to_numpy())[0])
        raise FormatError(f"{where(src, df.index[i], column)}: {raw.iloc[i]!r} is not a "
                          f"date and time{f' ({fmt})' if fmt else ''}")
    return vals.dt.as_unit("ns").astype("int64").to_numpy()


def split_ns(ns: np.ndarray, offset_ns: int | None = None) -> tuple[np.ndarray, int]:
    """``(t seconds, offset ns)``: the offset is the earliest stamp's whole second, so that
    ``offset + round(t * 1e9)`` gives the stamps back exactly."""
    ns = np.asarray(ns, dtype=np.int64)
    if offset_ns is None:
        offset_ns = int(ns.min() // 10**9 * 10**9) if ns.size else 0
    return (ns - offset_ns) / 1e9, int(offset_ns)


# -- exports of several files -----------------------------------------------------------------
class Bundle:
    """The files of an app's export: a zip, an unzipped folder, or a single file.

    Members are found by file name, case-insensitively, in any sub-folder
    (``find("Accelerometer.csv")``), or by a path ending (``find("meta/time.csv")``).
    """

    def __init__(self, path, what: str):
        import zipfile

        self.path = Path(path)
        self.what = what
        if not self.path.exists():
            raise FileNotFoundError(f"{what} {self.path} does not exist")
        self._zip = None
        if self.path.is_dir():
            files = [p for p in self.path.rglob("*") if p.is_file()]
            self._names = {p.relative_to(self.path).as_posix(): p for p in files}
        elif zipfile.is_zipfile(self.path):
            try:
                self._zip = zipfile.ZipFile(self.path)
            except (zipfile.BadZipFile, EOFError, OSError) as exc:
                raise FormatError(f"{self.path}: corrupt zip file ({exc})") from None
            self._names = {n: n for n in self._zip.namelist() if not n.endswith("/")}
        else:
            self._names = {self.path.name: self.path}
        self._names = {k: v for k, v in self._names.items()
                       if not Path(k).name.startswith(("._", ".")) and "__MACOSX" not in k}

    @property
    def is_single_file(self) -> bool:
        return self._zip is None and not self.path.is_dir()

    def names(self) -> list[str]:
        return sorted(self._names)

    def find(self, *candidates: str) -> str | None:
        """The first member matching one of ``candidates`` (a name or a path ending)."""
        for cand in candidates:
            c = cand.lower()
            for n in sorted(self._names, key=lambda k: (k.count("/"), k)):
                low = n.lower()
                if low == c or low.endswith("/" + c):
                    return n
        return None

    def source(self, member: str) -> str:
        return str(self.path) if self.is_single_file else f"{self.path}:{member}"

    def read_bytes(self, member: str) -> bytes:
        if self._zip is not None:
            import zipfile

            try:
                return self._zip.read(self._names[member])
            except (zipfile.BadZipFile, EOFError, OSError) as exc:  # bad CRC, torn member
                raise FormatError(f"{self.source(member)}: corrupt zip member ({exc})") from None
        return Path(self._names[member]).read_bytes()

    def table(self, member: str, **kwargs):
        """``read_table`` of one member."""
        src = self.source(member)
        text, enc = decode(self.read_bytes(member), src)
        df, src = read_table(None, text, name=src, **kwargs)
        df.attrs["encoding"] = enc
        return df, src

    def close(self):
        if self._zip is not None:
            self._zip.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
