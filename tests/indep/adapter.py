"""The one place the independent set touches the project: ``halfcar diagnose`` as a user runs it.

Through the command line only (``halfcar diagnose BAG --scenario S.yaml --json out.json``), so
the set does not depend on the diagnosis' Python API, which is being refactored, and sees
exactly what a user sees: a process of its own, or (``in_process=True``, for the test suite)
the same argument list given to the command's entry point, ``halfcar.cli.main``, in this
process (the same parsing, checks and outputs, without ~2 s of imports per run).
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path


def halfcar_command() -> list[str]:
    """The ``halfcar`` executable next to this interpreter, else the one on PATH."""
    here = Path(sys.executable).with_name("halfcar")
    if here.exists():
        return [str(here)]
    found = shutil.which("halfcar")
    if found is None:
        raise FileNotFoundError("no `halfcar` executable next to the interpreter or on PATH")
    return [found]


def diagnose(bag, scenario, json_out, *, candidates: list[str] | None = None,
             timeout: float = 900.0, in_process: bool = False) -> dict:
    """Run ``halfcar diagnose`` on one drive; the verdict, the top candidate and the time.

    ``in_process`` calls ``halfcar.cli.main`` with the same arguments here instead of starting
    ``halfcar`` (``timeout`` is then not enforced).

    Returns ``{"verdict", "top", "top_dbic", "verdict_dbic", "seconds", "returncode",
    "error", "json"}``; ``verdict`` is None when the command failed (``error`` says why:
    its last line of output).
    """
    args = ["diagnose", str(bag), "--scenario", str(scenario), "--json", str(json_out),
            "--force"]
    if candidates:
        args += ["--candidates", ",".join(candidates)]
    t0 = time.perf_counter()
    if in_process:
        rc, text = _run_in_process(args)
    else:
        env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", MPLBACKEND="Agg")
        try:
            p = subprocess.run([*halfcar_command(), *args], capture_output=True, text=True,
                               timeout=timeout, env=env)
            rc, text = p.returncode, (p.stdout + p.stderr)
        except subprocess.TimeoutExpired:
            rc, text = -1, f"timed out after {timeout:.0f} s"
    out = {"seconds": time.perf_counter() - t0, "returncode": rc, "verdict": None, "top": None,
           "top_dbic": None, "verdict_dbic": None, "error": None, "json": None}
    if rc != 0 or not Path(json_out).exists():
        lines = [ln for ln in text.strip().splitlines() if ln.strip()]
        out["error"] = lines[-1] if lines else f"exit {rc}"
        return out
    data = json.loads(Path(json_out).read_text())
    ranked = data.get("ranked") or []
    out["json"] = data
    out["verdict"] = data.get("verdict")
    if ranked:
        out["top"] = ranked[0].get("name")
        out["top_dbic"] = ranked[0].get("delta_bic")
        for c in ranked:
            if c.get("name") == out["verdict"]:
                out["verdict_dbic"] = c.get("delta_bic")
    # Reduced chi-square (residual whitened by the noise measured where the body is at rest)
    # of the model the diagnosis ends with: the base model plus the named effect, if any.
    base = data.get("base") or {}
    out["base_reduced_chi2"] = base.get("reduced_chi2")
    out["reduced_chi2"] = base.get("reduced_chi2")
    n = base.get("n")
    for c in ranked:
        if c.get("name") == out["verdict"] and c.get("chi2") is not None and n:
            out["reduced_chi2"] = float(c["chi2"]) / max(int(n) - int(c.get("k") or 0), 1)
    return out


def _run_in_process(args: list[str]) -> tuple[int, str]:
    """``halfcar.cli.main(args)`` here: its exit status and what it printed."""
    from halfcar.cli import main  # the project, only when asked to run in this process

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf), contextlib.redirect_stderr(buf):
        rc = main(args)
    return rc, buf.getvalue()
