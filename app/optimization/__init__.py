"""Scoring the assist optimizer on virtual subjects (pure: sim_backend and app.protocols only).

``virtual`` runs one optimize trial on a virtual subject and computes its true
objective; ``check`` runs whole searches against random search and the chapter's grid
(``assistlab optimize-check``, docs/optimize.md).
"""

from app.optimization.check import CheckResult, SubjectResult, run_check, virtual_search
from app.optimization.virtual import expected_rating, simulate_setting, true_objective, virtual_trial

__all__ = [
    "CheckResult",
    "SubjectResult",
    "run_check",
    "virtual_search",
    "expected_rating",
    "simulate_setting",
    "true_objective",
    "virtual_trial",
]
