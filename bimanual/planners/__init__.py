"""Planners (ours and the baselines) behind one interface.

A planner is a callable ``plan_task(task, scenario=None, *, seed=0, online=False,
params=None) -> Plan`` (:class:`bimanual.core.plan.Plan`); :func:`get_planner` looks one
up by name. Every planner writes the same plan format, checked by
:func:`bimanual.core.validate.validate_plan` and simulated by :mod:`bimanual.simulate`.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable

import numpy as np

from bimanual.errors import BimanualError

# name -> "module:function"
PLANNERS = {
    "ours": "bimanual.planners.ours:plan_task",
    "minimal-regrasp": "bimanual.planners.minimal_regrasp:plan_task",
    "random": "bimanual.planners.random_sampling:plan_task",
    "greedy": "bimanual.planners.greedy:plan_task",
    "ablation": "bimanual.planners.ablation:plan_task",
}


class PlannerError(BimanualError):
    """An unknown planner, or a planner that cannot plan the task."""


class NoPlanError(PlannerError):
    """No plan exists for the task (e.g. an operation no configuration can resist).

    Attributes:
        operation: the id of the operation that fails (or None).
        best_u: the lowest utilisation found for it (inf if none was checked).
    """

    def __init__(self, message: str, operation: str | None = None, best_u: float = float("inf")):
        super().__init__(message)
        self.operation = operation
        self.best_u = best_u


def raise_if_unresisted(cs, operations) -> None:
    """Raises :class:`NoPlanError` naming the first operation that no candidate of ``cs``
    (:class:`bimanual.core.candidates.CandidateSet`) resists, with its best utilisation."""
    for m, op in enumerate(operations):
        if not cs.stable[m].any():
            finite = cs.u[m][np.isfinite(cs.u[m])]
            best = float(finite.min()) if len(finite) else float("inf")
            raise NoPlanError(
                f"operation {op.id!r}: no configuration resists it "
                f"(best utilisation {best:.3f}, stable needs <= 1)",
                op.id,
                best,
            )


def planner_names() -> tuple[str, ...]:
    return tuple(PLANNERS)


def get_planner(name: str) -> Callable:
    """The planning function called ``name`` (one of :data:`PLANNERS`)."""
    if name not in PLANNERS:
        raise PlannerError(f"unknown planner {name!r}; expected one of {', '.join(PLANNERS)}")
    module, func = PLANNERS[name].split(":")
    return getattr(importlib.import_module(module), func)
