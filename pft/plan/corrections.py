"""The user's corrections of a plan's segmentation, checked against the trials before learning.

A correction is either keyframes for a trial (trial index → keyframes) or the
acceptance of a trial's proposed segmentation (a trial index). Both apply only
to trials without keyframes of their own (``D["key"]``, :mod:`~pft.plan.keyframes`).
"""

from __future__ import annotations

from typing import Mapping, Sequence

from ..trajectory import Trajectory
from .keyframes import check_keyframes, keyframes_of


def check_corrections(demos: Sequence[Trajectory], keyframes: Mapping[int, Sequence[int]],
                      accept: Sequence[int]) -> None:
    """Check ``keyframes`` (trial → keyframes) and ``accept`` (trials) against the trials ``demos``.

    Each names a trial index without keyframes of its own, each trial is corrected
    at most once, and given keyframes are interior indexes, as many as the keyframed
    trials have. ``ValueError`` messages start with the field path
    (``.keyframes.2: ...``, ``.accept: ...``, ``.demos[0].D.key: ...``).
    """
    own = []
    for i, d in enumerate(demos):
        try:
            own.append(keyframes_of(d).size > 0)
        except ValueError as exc:
            raise ValueError(f".demos[{i}].D.key: {exc}") from None
    for field, trials in ((".keyframes.{j}", keyframes), (".accept", accept)):
        for j in trials:
            if not 0 <= j < len(demos):
                raise ValueError(f"{field.format(j=j)}: '{j}' is not a trial index (0..{len(demos) - 1})")
            if own[j]:
                raise ValueError(f"{field.format(j=j)}: trial {j} carries keyframes of its own (D['key'])")
    counts = {len(keyframes_of(d)) for d, has in zip(demos, own) if has}
    for j, k in keyframes.items():
        n = len(check_keyframes(list(k), demos[j].n_steps, f".keyframes.{j}"))
        if len(counts) == 1 and n not in counts:
            raise ValueError(f".keyframes.{j}: expected {min(counts)} keyframes (as the keyframed trials), got {n}")
    both = set(accept) & set(keyframes)
    if both:
        raise ValueError(f".accept: trial {min(both)} is in keyframes too; give one or the other")
    if len(set(accept)) != len(accept):
        raise ValueError(f".accept: a trial is listed twice in {list(accept)}")
