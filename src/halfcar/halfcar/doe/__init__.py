"""Design of experiments, response-surface regression and desirability optimisation.

Pure core (no rclpy): :mod:`.design` (designs and the coded factor space),
:mod:`.responses` (scalar responses from the batched simulator),
:mod:`.iso2631` (Wk weighting, VDV), :mod:`.regression` (statsmodels fits,
ANOVA), :mod:`.desirability` (Derringer-Suich), :mod:`.optimize`
(surrogate and direct optimisers), :mod:`.study` (the whole procedure),
:mod:`.paper` (the Table 4 worked example), :mod:`.pareto`, :mod:`.plots`,
:mod:`.report`.
"""

import importlib

_LAZY = {
    "PAPER_FACTORS": "halfcar.doe.design", "FactorSpace": "halfcar.doe.design",
    "make_design": "halfcar.doe.design",
    "Desirability": "halfcar.doe.desirability", "DesirabilitySet": "halfcar.doe.desirability",
    "RESPONSES": "halfcar.doe.responses", "Manoeuvre": "halfcar.doe.responses",
    "evaluate": "halfcar.doe.responses",
    "DoeConfig": "halfcar.doe.study", "StudyResult": "halfcar.doe.study",
    "run_study": "halfcar.doe.study",
}
__all__ = list(_LAZY)


def __getattr__(name):
    # Lazy: importing a submodule (e.g. for the CLI's option lists) stays cheap.
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
