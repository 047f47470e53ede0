"""The planner: the paper's Problem 2 as a CasADi NLP, built once and solved warm, with fallbacks.

:mod:`.nlp` states and builds the NLP (named parameters), :mod:`.planner` solves it per replan,
:mod:`.guesses` gives Ipopt its initial guess, :mod:`.brake` the last fallback, :mod:`.request`
the request and result values.
"""

from companion.planning.brake import brake_trajectory
from companion.planning.nlp import density_domain
from companion.planning.planner import Planner
from companion.planning.request import PlanRequest, PlanResult

__all__ = ["PlanRequest", "PlanResult", "Planner", "brake_trajectory", "density_domain"]
