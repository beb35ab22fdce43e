"""Plan learning (thesis chapter 6): sequences of activities, auto-segmentation, unknown activities.

Modules, one concept each: :mod:`~pft.plan.keyframes` (Definition 9, the
``D["key"]`` channel), :mod:`~pft.plan.voting` (Alg. 6.2 and the vote of
sec. 6.1), :mod:`~pft.plan.segmentation` (Alg. 6.4–6.5),
:mod:`~pft.plan.optimize` (Alg. 6.6), :mod:`~pft.plan.learn` (Alg. 6.1,
6.3, validation), :mod:`~pft.plan_tube` (Alg. 6.7), :mod:`~pft.plan.durations`
(gamma durations of activities) and :mod:`~pft.plan.online` (online plan
recognition, sec. 8.1.3).
"""

from .durations import Duration, fit_durations
from .keyframes import (KEY, add_keyframes, has_keyframes, keyframes_of, proportional_keyframes,
                        segmentation_error, split, step_labels)
from .learn import (PlanLearning, Proposal, TrialSegmentation, Verdict, auto_segment, learn_plan,
                    learn_unknown_activities)
from .optimize import SegmentScorer, update_using_recognition_optimization
from .segmentation import update_using_motion_variables
from ..plan_tube import activity_tubes, carried_points, plan_features, plan_tube, state_at_end
from .online import PlanBelief, PlanRecognizer, PlanResult
from .voting import PLAN_TAU, Vote, vote_sequence

__all__ = [
    "KEY", "add_keyframes", "has_keyframes", "keyframes_of", "proportional_keyframes", "segmentation_error",
    "split", "step_labels", "PlanLearning", "Proposal", "TrialSegmentation", "Verdict", "auto_segment",
    "learn_plan", "learn_unknown_activities", "SegmentScorer", "update_using_recognition_optimization",
    "update_using_motion_variables", "carried_points", "plan_features", "plan_tube", "state_at_end",
    "PLAN_TAU", "Vote", "vote_sequence", "Duration", "fit_durations", "activity_tubes", "PlanBelief",
    "PlanRecognizer", "PlanResult",
]
