"""The progress prior of the recognizer's posterior (thesis sec. 5.3) and an alternative.

``"thesis"``: ``log((n* + 1)/N)``, the share of the tube the execution has matched
(sec. 5.3): it keeps a tube that explains only its beginning from winning at the end,
but at a given elapsed time it favours the shorter tubes, which are further along.

``"time"``: ``log p(t | n*)``, the density of the elapsed time t at the matched step
under the tube's time statistics (``time_mean``, ``time_std``: the demonstrations'
timing, so their durations), the term :func:`pft._kernels.advance` already minimizes
for n*. It is neutral to tube length (a tube matched where its demonstrations were
at time t scores alike whatever its length) and still low for a tube matched at its
start late in the execution.

Diagnosis (world2d: the benchmarks' per-fifth tables and a per-sample dump of the
log likelihoods under each prior). The early errors of variable-env are ``to_bin``
and ``to_x`` taken for ``left`` in the first 40 % of the motion (left is the shortest
tube); ``left`` itself is right from its first samples. In static-env they sit in the
first fifth: ``cw``, ``ox``, ``to_bin``, ``to_x``, ``ccw`` taken for ``left``, and the
mirrored pairs (``ox``/``xo``, ``ccw``/``to_bin``) for each other. The prior is not
what decides them: with either prior, or none, the per-sample share correct barely
moves, because the mean log density of the matched path
(``S/L``) favours ``left`` by more than the prior's difference: the three motions
leave the same start, where the tube with the tightest covariance wins. An earlier
right answer needs discriminative information that the start of these motions does
not carry (:mod:`benchmarks.prefix_oracle` estimates how much of their time is ambiguous
even to a classifier given fresh demonstrations in each test's own environment); what the
recognizer can say early is *how safe* its answer is (:mod:`pft.decision`).

Matched progress (``progress``): the thesis takes n* anywhere in the tube at every update
(``"free"``). In a motion that repeats a loop (anchor the rope left, then right) the
second loop matches the first as well, n* jumps back to it, and its progress prior drops
for the right tube while a rival's does not. ``"monotone"`` keeps n* within
:data:`MONOTONE_BACK` of the tube behind the episode's furthest point, as a DTW band would; that
point is n*'s maximum so far. The price is that a forward jump of n* into a later, similar part of
the tube (the second loop while the hand is in the first) drags the band along and is not undone.
``"paced"`` lets the furthest point follow n* no faster than :data:`PACE` times the tube's mean pace
(its steps over its mean duration), as a DTW's slope constraint would (Sakoe and Chiba): such a
jump does not drag the band, so n* can come back; a real advance keeps n* ahead until the furthest
point has caught up. It starts at the tube's start, where the DTW path does. On the validation seeds
(world3d and wam seeds 1–2) every pace bound tried lowered world3d's accuracy at 25 % of the motion
and left wam's share of time correct as it was: at 8 times the pace a jump of a third of the tube is
caught up with in a few tenths of a second.

``"path"`` (the default) anchors the band where the DTW has got to rather than where n* has been: n*
is at most :data:`MONOTONE_BACK` of the tube behind the column's open end, the step whose best path
has the largest mean log density (the open-end DTW's match of the execution so far). A path that
skips a loop to reach a later, similar part of the tube pays for every step it skips, so the open
end stays with the hand where n* jumps. The case is a figure 8 whose crossing the hand reaches late:
in a slow anchor_lr test both anchor tubes' n* jumped from the approach to the crossing between
their loops, 94 steps ahead, while the hand was 3 cm short of it, and the monotone band then held
anchor_lr's n* out of its own first loop for the rest of that loop. Ahead of the open end n* is as
free as under ``"monotone"``, so a tube whose timing says it should be further still meets the hand
there. ``benchmarks/results/wam-findings.md`` (session 13) has the validation.

Once the motion is over, the thesis scores complete motions. A prefix of a longer tube can explain
a finished motion as well as the whole of the right one: ``reach`` (the gripper stays open on the
cup) is ``grasp`` up to its closing. Every progress but ``"free"`` therefore scores a tube matched over at least
:data:`REST_FROM` of its steps no higher than its whole length (the DTW column's last cell,
progress prior 0) while the hand rests after having moved: its velocity, smoothed over
:data:`REST_TIME`, below :data:`REST_SHARE` of the fastest speed the recognizer admits
(:func:`pft.tube_stack.stack_tubes`' ``max_speed``). The tube whose remaining steps the resting
hand does not match (the closed gripper of ``grasp``) then loses; a pause earlier in a motion is not
scored as its whole tube. A tube matched before :data:`REST_FROM` while the hand rests, at a step its
demonstrations were at ``z`` standard deviations of their time earlier (z > 0), also scores the log
chance that an execution is still there, ``log 2Φ(−z)`` (the survival of a Gaussian time at that
step, 0 at z ≤ 0): a hand held still beside the bowl for longer than ``pour_into``'s demonstrations
waited before their tilt is more likely ``hold_over`` done than a pour not yet begun, which the
thesis' prior, ``log((n* + 1)/N)``, says by 0.3 nats at most and the time only through n*. Tubes without velocity channels have no rest.
"""

from __future__ import annotations

import math

PRIORS = ("thesis", "time")
DEFAULT_PRIOR = "thesis"
PROGRESS = ("free", "monotone", "paced", "path")
DEFAULT_PROGRESS = "path"
MONOTONE_BACK = 0.05  # share of a tube's steps n* may fall behind its band's anchor (a DTW band's width)
PACE = 8.0            # "paced": the furthest point's speed bound, in multiples of the tube's mean steps per second
REST_SHARE = 0.01     # smoothed speed of a resting hand, at most, as a share of the recognizer's max_speed
REST_TIME = 0.2       # seconds: time constant of the velocity smoothing that detects a rest
REST_FROM = 0.75      # share of its steps a tube's n* must have reached for a rest to score the whole tube


def back_share(progress: str) -> float:
    """The share of a tube's steps n* may fall behind the episode's furthest point under ``progress``:
    ``"free"`` (the thesis: n* anywhere in the tube), else :data:`MONOTONE_BACK`."""
    if progress not in PROGRESS:
        raise ValueError(f"progress: expected one of {', '.join(PROGRESS)}, got {progress!r}")
    return math.inf if progress == "free" else MONOTONE_BACK


def pace_bound(progress: str) -> float:
    """How many times the tube's mean steps per second the furthest point may advance under
    ``progress``: :data:`PACE` for ``"paced"``, else unbounded."""
    back_share(progress)
    return PACE if progress == "paced" else math.inf


def by_path(progress: str) -> bool:
    """Whether the band under ``progress`` trails the DTW column's open end (``"path"``) rather than
    n*'s furthest point."""
    back_share(progress)
    return progress == "path"


def rest_share(progress: str) -> float:
    """The share of the recognizer's ``max_speed`` below which a smoothed speed is a rest that
    scores whole tubes under ``progress``: none (0) for ``"free"``, else :data:`REST_SHARE`."""
    return 0.0 if back_share(progress) == math.inf else REST_SHARE


def prior_code(prior: str) -> int:
    """The kernel's code of ``prior`` (its index in :data:`PRIORS`)."""
    if prior not in PRIORS:
        raise ValueError(f"prior: expected one of {', '.join(PRIORS)}, got {prior!r}")
    return PRIORS.index(prior)
