"""The paper's metrics of a learned vector field (section V, Table 2)."""

from ._errors import (
    constraint_violation,
    evaluate_on_test_trajectory,
    field_error,
    paper_metrics,
    planar_error,
)
from ._scorers import ConstraintViolationScorer, RolloutErrorScorer, field_error_scorer

__all__ = [
    "field_error",
    "constraint_violation",
    "planar_error",
    "paper_metrics",
    "evaluate_on_test_trajectory",
    "field_error_scorer",
    "ConstraintViolationScorer",
    "RolloutErrorScorer",
]
