"""Test-wide set-up: DDS stays on this machine, each test process gets its own domain."""

import os
import subprocess
import sys
import zlib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.setdefault("MPLBACKEND", "Agg")

# One ROS domain per xdist worker, offset by a hash of the checkout path so two
# checkouts testing at once on one machine do not hear each other.
_worker = os.environ.get("PYTEST_XDIST_WORKER", "gw0")
_index = int(_worker[2:]) if _worker[2:].isdigit() else 0
_base = int(os.environ.get("HALFCAR_DOMAIN_BASE", 10 + (zlib.crc32(str(ROOT).encode()) % 40) * 2))
os.environ["ROS_DOMAIN_ID"] = str(_base + _index)

#: The slowest modules, longest first (their summed ``--durations`` on a loaded machine,
#: 2026-12-24, after the plug-in and independent sweeps moved to bench/). With
#: ``-n 2 --dist loadscope --no-loadscope-reorder`` (``make test``) each module runs whole on
#: one worker (a module's fixtures are built once) in this order, the others after them in
#: file order: the long ones start first and the two workers end together.
SLOW_MODULES = (
    "test_lab.py", "test_plugin_drive.py", "test_estimator_qos.py", "test_roadfit.py",
    "test_realdrives.py", "test_estimator_fast.py", "test_scale.py",
    "test_independent_diagnose.py", "test_estimator_node.py", "test_two_effects.py",
    "test_outside_library.py", "test_events.py", "test_hidden_effects.py",
    "test_colcon_layout.py", "test_optimizer_node.py", "test_estimator_highrate.py",
    "test_node_shutdown.py", "test_sensor.py", "test_cli_conventions.py", "test_bag_dds.py",
    "test_estimator_replay.py", "test_residual_monitor_node.py", "test_noisemodel.py",
    "test_solver.py", "test_diagnose_ladder.py",
)


def pytest_collection_modifyitems(session, config, items):
    """Run the modules of :data:`SLOW_MODULES` first, in its order (a stable sort)."""
    rank = {name: i for i, name in enumerate(SLOW_MODULES)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))


def pytest_configure(config):
    """On a checkout's first ``-n N`` run, compile the numba kernels once, beside collection.

    Each process that meets a kernel before its cache (``cache=True``, beside the source) is
    written compiles it (~3 s CPU): on a fresh clone both xdist workers did, at once, in their
    first diagnosis. One compile started here, while the workers import and collect (~12 s
    CPU each), writes the cache they and their CLI subprocesses then load.
    """
    if os.environ.get("PYTEST_XDIST_WORKER") or not getattr(config.option, "numprocesses", None):
        return
    cache = Path(os.environ.get("NUMBA_CACHE_DIR") or ROOT / "src")
    if next(cache.rglob("_numba_kernels.*.nbi"), None) is not None:
        return  # compiled by an earlier run (numba itself recompiles a stale entry)
    config._halfcar_warm_up = subprocess.Popen(
        [sys.executable, "-c", "from halfcar.sim import compiled; compiled.warm_up()"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


def pytest_unconfigure(config):
    """Wait for the kernels' compile of :func:`pytest_configure` (never left running)."""
    proc = getattr(config, "_halfcar_warm_up", None)
    if proc is not None:
        proc.wait()
