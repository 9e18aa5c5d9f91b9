"""Test-wide set-up: DDS stays on this machine, each test process gets its own domain."""

import os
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
