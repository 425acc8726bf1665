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


MOTION_CHECKED = ("ours", "ablation")
"""The planners that take ``PlannerParams.motion_check`` (:mod:`bimanual.planners.ours`)."""


def planner_call_kwargs(name: str, motion_check: bool | str = True) -> dict:
    """Keyword arguments of planner ``name``'s call for the command line's motion-check
    choice: True (the default check), False or ``"none"`` (``--no-motion-check``),
    ``"paths"`` or ``"rollout"`` (``--motion-check``; ``PlannerParams.motion_check`` of
    ours and the ablation); a PlannerError for the other planners (they have none)."""
    if motion_check is True:
        return {}
    if name not in MOTION_CHECKED:
        flag = "--no-motion-check" if motion_check is False else "--motion-check"
        raise PlannerError(f"{flag} applies to {', '.join(MOTION_CHECKED)}, not to {name!r}")
    from bimanual.planners.ours import PlannerParams

    return {"params": PlannerParams(motion_check="none" if motion_check is False else motion_check)}


class PlannerError(BimanualError):
    """An unknown planner, or a planner that cannot plan the task."""


class NoPlanError(PlannerError):
    """No plan exists for the task (e.g. an operation no configuration can resist).

    Attributes:
        operation: the id of the operation that fails (or None).
        best_u: the lowest utilisation found for it (inf if none was checked).
        motion_rejections: the motion check's rejections when they left the search
            without a plan (our planner then plans again without the check), else None.
    """

    def __init__(self, message: str, operation: str | None = None, best_u: float = float("inf")):
        super().__init__(message)
        self.operation = operation
        self.best_u = best_u
        self.motion_rejections: list[str] | None = None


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
