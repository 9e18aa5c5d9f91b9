"""Design of experiments, response-surface regression and desirability optimisation.

Pure core (no rclpy): :mod:`.design` (designs and the coded factor space),
:mod:`.responses` (scalar responses from the batched simulator),
:mod:`.iso2631` (Wk weighting, VDV), :mod:`.regression` (statsmodels fits,
ANOVA), :mod:`.desirability` (Derringer-Suich), :mod:`.optimize`
(surrogate and direct optimisers), :mod:`.study` (the whole procedure),
:mod:`.paper` (the Table 4 worked example), :mod:`.pareto`, :mod:`.plots`,
:mod:`.report`.
"""

from .design import PAPER_FACTORS, FactorSpace, make_design
from .desirability import Desirability, DesirabilitySet
from .responses import RESPONSES, Scenario, evaluate
from .study import DoeConfig, StudyResult, run_study

__all__ = ["PAPER_FACTORS", "FactorSpace", "make_design", "Desirability", "DesirabilitySet",
           "RESPONSES", "Scenario", "evaluate", "DoeConfig", "StudyResult", "run_study"]
