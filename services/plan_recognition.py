"""Plan recognition beside the activity recognizer in the recognizer service (thesis sec. 8.1.3).

:func:`build` gives the lifecycle's recognizer: a :class:`~pft.Recognizer` as
before, wrapped in :class:`WithPlans` when the library holds plans, so that every
sample also updates a :class:`~pft.plan.online.PlanRecognizer` (its cost per
sample is bounded, see :mod:`pft.plan.online`) and the lifecycle publishes its
:attr:`WithPlans.plan_result` on ``pft/robots/{robot}/plan``.
"""

from __future__ import annotations

import logging
from typing import TYPE_CHECKING

from pft import RecognitionResult, Recognizer, State, TaskLibrary, open_set
from pft.decision import rule_of

if TYPE_CHECKING:  # pft.plan (scipy.stats) is imported only for a library with plans: a faster service start
    from pft.plan.online import PlanRecognizer, PlanResult

log = logging.getLogger(__name__)


class WithPlans:
    """An activity recognizer and a plan recognizer of the same library and T(0), fed together."""

    def __init__(self, recognizer: Recognizer, plans: PlanRecognizer) -> None:
        self.recognizer, self.plans = recognizer, plans
        self.plan_result: PlanResult | None = None

    @property
    def tubes(self):
        return self.recognizer.tubes

    def update(self, state: State) -> RecognitionResult:
        """The activity recognizer's result; the plan recognizer's is kept in :attr:`plan_result`."""
        result = self.recognizer.update(state)
        self.plan_result = self.plans.update(state)
        return result


def build(library: TaskLibrary, environment: State, tau: float,
          unknown_rule: str = open_set.DEFAULT_RULE) -> Recognizer | WithPlans | None:
    """``Recognizer(library, T(0))`` (None for an empty library) with the open-set rule ``unknown_rule``,
    deciding by the rule the library's entries store (:func:`pft.decision.rule_of`),
    with the plans' recognizer when the library holds plans that
    carry durations (a plan learned before durations existed is logged and skipped)."""
    if not len(library):
        return None
    recognizer = Recognizer(library, environment, tau=tau, rule=unknown_rule, decision=rule_of(library))
    if not any(e.is_plan for e in library):
        return recognizer
    from pft.plan.online import PlanRecognizer
    try:
        return WithPlans(recognizer, PlanRecognizer(library, environment))
    except ValueError as exc:
        log.warning("no plan recognition for this library: %s", exc)
        return recognizer
