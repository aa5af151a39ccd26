"""Coordinated-turn planning (paper section 3.2): types, metrics and the CasADi NLP."""

from .envelope import load_envelope
from .nlp import DEFAULT_SMOOTHNESS, SMOOTHNESS_TERMS, TurnPlanner, get_planner, plan_turn
from .types import (
    FT_TO_M,
    G_MPS2,
    KT_TO_MPS,
    Envelope,
    EnvelopeError,
    PlannerConfigError,
    PlannerInfeasible,
    PlanResult,
    Trajectory,
    TurnRequest,
    Weights,
    WeightsError,
)

__all__ = [
    "DEFAULT_SMOOTHNESS", "SMOOTHNESS_TERMS", "FT_TO_M", "G_MPS2", "KT_TO_MPS", "Envelope", "EnvelopeError", "PlannerConfigError",
    "PlannerInfeasible", "PlanResult", "WeightsError",
    "Trajectory", "TurnPlanner", "TurnRequest", "Weights", "get_planner", "load_envelope", "plan_turn",
]
