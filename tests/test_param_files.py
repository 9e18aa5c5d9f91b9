"""Every node's param file lists every parameter with the default the code declares (issue 22).

``config/<node>.yaml`` says "every one, with its default"; a file that drifts from the code
(estimator.yaml gave ``reliable, depth 100`` while the node uses ``best_effort, depth 5``) tells
a user the wrong default. Compared here against what each node declares, without ROS.
"""

import math
import re
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]


def _declared(node):
    if node == "estimator":
        from halfcar_estimator import config

        return {s.name: s.default for s in config.SPECS}
    if node == "residual_monitor":
        from halfcar_estimator import monitor_config

        return {s.name: s.default for s in monitor_config.SPECS}
    if node == "simulator":
        from halfcar_sim import config

        return {s.name: s.default for s in config.SPECS}
    from halfcar.doe.settings import DEFAULTS
    from halfcar_optimizer.optimizer_node import NODE_DEFAULTS

    return {**DEFAULTS, **NODE_DEFAULTS}


FILES = {"estimator": "halfcar_estimator/config/estimator.yaml",
         "residual_monitor": "halfcar_estimator/config/residual_monitor.yaml",
         "simulator": "halfcar_sim/config/simulator.yaml",
         "optimizer": "halfcar_optimizer/config/optimizer.yaml"}


def _same(a, b) -> bool:
    if isinstance(a, (list, tuple)) or isinstance(b, (list, tuple)):
        # ROS cannot declare an empty string array from YAML: [""] stands for []
        def norm(v):
            return [x for x in (v or []) if x != ""]
        return norm(list(a)) == norm(list(b))
    if isinstance(a, bool) or isinstance(b, bool):
        return a is b
    if isinstance(a, (int, float)) and isinstance(b, (int, float)):
        return math.isclose(float(a), float(b), rel_tol=1e-12, abs_tol=0.0) or (
            math.isnan(float(a)) and math.isnan(float(b)))
    return a == b


@pytest.mark.parametrize("node", sorted(FILES))
def test_param_file_matches_the_declared_defaults(node):
    text = (ROOT / "src" / FILES[node]).read_text()
    given = yaml.safe_load(text)["/**"]["ros__parameters"]
    declared = _declared(node)
    # a file may set a value other than the default when its comment says "(default X)":
    # then X is what must match the code
    noted = {}
    for ln in text.splitlines():
        m = re.match(r"\s+([\w.]+):[^#]*#.*\(default ([^)]*)\)", ln)
        if m:
            noted[m.group(1)] = yaml.safe_load(m.group(2))
    missing = sorted(set(declared) - set(given))
    unknown = sorted(set(given) - set(declared))
    wrong = {k: (noted.get(k, given[k]), declared[k]) for k in sorted(set(given) & set(declared))
             if not _same(noted.get(k, given[k]), declared[k])}
    assert not missing and not unknown and not wrong, (FILES[node], missing, unknown, wrong)
