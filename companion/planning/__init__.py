"""The planner: the paper's Problem 2 as a CasADi NLP, built once and solved warm, with fallbacks."""

from companion.planning.planner import Planner, PlanRequest, PlanResult, brake_trajectory

__all__ = ["PlanRequest", "PlanResult", "Planner", "brake_trajectory"]
