"""Property-based fault tests: every reader meets random bytes, truncations and type swaps with
the project's own error (a message naming the file), never an unexpected exception.

Readers: the scenario loader (ScenarioError), the phone importers (FormatError) and the bag
reader (BagError). ``HYPOTHESIS_PROFILE=thorough`` runs many more examples (not in ``make
test``).
"""

import copy
import os
import tempfile
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from halfcar.io import bag_format, bag_read, bag_write
from halfcar.io.importers import FormatError, importers
from halfcar.io.scenario import ScenarioError, load_scenario, scenario_from_dict

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = ROOT / "scenarios" / "suv_bump_10kmh.yaml"

# "ci" is derandomised: the same examples on every run, so the suite is never flaky; run
# HYPOTHESIS_PROFILE=thorough (random, many examples) to hunt for new escapes.
settings.register_profile("ci", max_examples=40, deadline=None, derandomize=True,
                          suppress_health_check=[HealthCheck.too_slow])
settings.register_profile("thorough", deadline=None,
                          max_examples=int(os.environ.get("HYPOTHESIS_EXAMPLES", 2000)),
                          suppress_health_check=[HealthCheck.too_slow])
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))

# Values of every YAML type, including the awkward ones.
ANY = st.one_of(st.none(), st.booleans(), st.integers(-10**20, 10**20),
                st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=12),
                st.lists(st.integers(-3, 3), max_size=4),
                st.dictionaries(st.text(max_size=5), st.integers(), max_size=3))


def _tmpfile(data: bytes, suffix: str) -> Path:
    fd, name = tempfile.mkstemp(suffix=suffix)
    with os.fdopen(fd, "wb") as f:
        f.write(data)
    return Path(name)


# -- scenario loader --------------------------------------------------------------------------
def _load(data: bytes):
    p = _tmpfile(data, ".yaml")
    try:
        return load_scenario(p)
    except ScenarioError as exc:
        assert str(exc)
        return None
    finally:
        p.unlink()


@given(st.binary(max_size=400))
def test_scenario_loader_random_bytes(data):
    _load(data)


@given(st.data())
def test_scenario_loader_truncations(data):
    text = SCENARIO.read_bytes()
    _load(text[:data.draw(st.integers(0, len(text)))])


def _leaves(d, prefix=()):
    if isinstance(d, dict):
        for k, v in d.items():
            yield prefix + (k,)
            yield from _leaves(v, prefix + (k,))
    elif isinstance(d, list):
        for i, v in enumerate(d):
            yield prefix + (i,)
            yield from _leaves(v, prefix + (i,))


@given(st.data())
def test_scenario_loader_type_swaps(data):
    base = yaml.safe_load(SCENARIO.read_text())
    paths = list(_leaves(base))
    doc = copy.deepcopy(base)
    for _ in range(data.draw(st.integers(1, 3))):
        path = data.draw(st.sampled_from(paths))
        node = doc
        try:
            for k in path[:-1]:
                node = node[k]
            node[path[-1]] = data.draw(ANY)
        except (KeyError, IndexError, TypeError):
            continue  # an earlier swap replaced a parent
    try:
        scenario_from_dict(doc, source="fuzz", base_dir=SCENARIO.parent)
    except ScenarioError as exc:
        assert "fuzz" in str(exc)


# -- importers --------------------------------------------------------------------------------
def _sample(write, suffix) -> bytes:
    """A valid export written by tests/phone_samples.py (independent of the importers)."""
    p = Path(tempfile.mkdtemp()) / f"sample{suffix}"
    write(p)
    return p.read_bytes()


_T = np.arange(0, 2, 0.01)
_ACC = np.tile([0.1, 0.2, 9.81], (_T.size, 1))
_GYR = np.tile([0.01, -0.02, 0.0], (_T.size, 1))


def _phyphox_bytes() -> bytes:
    from phone_samples import phyphox_csv

    return _sample(lambda p: phyphox_csv(p, _T, acc=_ACC, gyr=_GYR), ".csv")


def _matlab_bytes() -> bytes:
    from phone_samples import matlab_csv, matlab_datetimes

    return _sample(lambda p: matlab_csv(p, matlab_datetimes(_T), acc=_ACC, gyr=_GYR), ".csv")


def _sensor_logger_bytes() -> bytes:
    from phone_samples import sensor_logger_zip

    return _sample(lambda p: sensor_logger_zip(p, 1_800_000_000_000_000_000, _T, _ACC, _T,
                                               _GYR), ".zip")


FORMATS = {"phyphox": (_phyphox_bytes, ".csv"), "matlab-mobile": (_matlab_bytes, ".csv"),
           "sensor-logger": (_sensor_logger_bytes, ".zip")}


#: Escapes already found and tracked by test_importer_escapes_found_by_the_fuzz (the importers
#: helper's to fix): tolerated here so the fuzz keeps looking for new ones. Empty this when
#: those tests XPASS.
KNOWN_ESCAPES: dict = {}


def _import(fmt, data: bytes, *, tolerate=True):
    p = _tmpfile(data, FORMATS[fmt][1])
    try:
        return importers()[fmt](p)
    except FormatError as exc:
        assert str(exc)
        return None
    except Exception as exc:
        if tolerate and type(exc).__name__ in KNOWN_ESCAPES.get(fmt, ()):
            return None
        raise
    finally:
        p.unlink()


@pytest.mark.parametrize("fmt", FORMATS)
def test_importer_reads_its_own_sample(fmt):
    """The samples below are valid: the fuzz starts from a file that imports."""
    imu = _import(fmt, FORMATS[fmt][0]())
    assert imu is not None and len(imu) > 10


@pytest.mark.parametrize("fmt, corrupt, escapes", [
    ("matlab-mobile", lambda b: b.replace(b"-2026 ", b"-0202 ", 1), "OutOfBoundsDatetime"),
    ("sensor-logger", lambda b: b.replace(b"seconds_elapsed", b"seconds_elapsex", 1),
     "BadZipFile"),
])
def test_importer_escapes_found_by_the_fuzz(fmt, corrupt, escapes):
    """Found by HYPOTHESIS_PROFILE=thorough: a year-202 timestamp (pandas' OutOfBoundsDatetime)
    and a zip member with a bad CRC (BadZipFile) escaped the importers; both must now be a
    FormatError naming the file (or the file reads)."""
    try:
        _import(fmt, corrupt(FORMATS[fmt][0]()), tolerate=False)
    except Exception as exc:  # the escape: anything but FormatError
        assert type(exc).__name__ != escapes, f"{fmt} importer lets {escapes} escape"
        raise
    # no escape any more: the importer raised FormatError or read the file


@pytest.mark.parametrize("fmt", FORMATS)
@given(data=st.binary(max_size=600))
def test_importers_random_bytes(fmt, data):
    _import(fmt, data)


@pytest.mark.parametrize("fmt", FORMATS)
@given(data=st.data())
def test_importers_truncations_and_flipped_bytes(fmt, data):
    raw = bytearray(FORMATS[fmt][0]())
    raw = raw[:data.draw(st.integers(0, len(raw)))]
    for _ in range(data.draw(st.integers(0, 3))):
        if raw:
            raw[data.draw(st.integers(0, len(raw) - 1))] = data.draw(st.integers(0, 255))
    _import(fmt, bytes(raw))


# -- bag reader -------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def bags(tmp_path_factory):
    from halfcar.sim.imu import ImuSeries

    root = tmp_path_factory.mktemp("fuzzbags")
    n = 50
    imu = ImuSeries(np.arange(n) / 10, np.random.default_rng(0).normal(size=(n, 3)),
                    np.zeros((n, 3)))
    return {s: bag_write.write_imu_bag(root / s, imu, storage=s) for s in bag_format.STORAGES}


def _read_bag(folder: Path):
    try:
        bag_read.bag_info(folder)
        return bag_read.read_imu(folder)
    except bag_format.BagError as exc:
        assert str(folder) in str(exc) or folder.name in str(exc)
        return None


def _with_file(src: Path, name: str, data: bytes) -> Path:
    import shutil

    d = Path(tempfile.mkdtemp()) / src.name
    shutil.copytree(src, d)
    (d / name).write_bytes(data)
    return d


@pytest.mark.parametrize("storage", bag_format.STORAGES)
@settings(suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(data=st.data())
def test_bag_reader_truncated_or_flipped_storage(bags, storage, data):
    src = bags[storage]
    f = next(p for p in src.iterdir() if p.suffix in (".db3", ".mcap"))
    raw = bytearray(f.read_bytes())
    raw = raw[:data.draw(st.integers(0, len(raw)))]
    for _ in range(data.draw(st.integers(0, 4))):
        if raw:
            raw[data.draw(st.integers(0, len(raw) - 1))] = data.draw(st.integers(0, 255))
    _read_bag(_with_file(src, f.name, bytes(raw)))


@pytest.mark.parametrize("storage", bag_format.STORAGES)
@settings(suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(data=st.binary(max_size=300))
def test_bag_reader_random_storage_bytes(bags, storage, data):
    src = bags[storage]
    f = next(p for p in src.iterdir() if p.suffix in (".db3", ".mcap"))
    _read_bag(_with_file(src, f.name, data))


@settings(suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(data=st.data())
def test_bag_reader_metadata_type_swaps_and_truncations(bags, data):
    src = bags["sqlite3"]
    text = (src / "metadata.yaml").read_text()
    if data.draw(st.booleans()):
        out = text[:data.draw(st.integers(0, len(text)))]
    else:
        doc = yaml.safe_load(text)
        paths = list(_leaves(doc))
        path = data.draw(st.sampled_from(paths))
        node = doc
        for k in path[:-1]:
            node = node[k]
        node[path[-1]] = data.draw(ANY)
        out = yaml.safe_dump(doc)
    _read_bag(_with_file(src, "metadata.yaml", out.encode()))
