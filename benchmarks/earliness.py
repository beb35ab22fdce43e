"""Earliness of online recognition, shared by the recognition benchmarks (world2d, LASA).

Per test motion of ``n`` samples, with the method's best label after every sample:

``settle``
    the fraction of the motion after which the best label stays right to the end:
    ``k / n`` with ``k`` the index after the last wrong sample (0 right from the first
    sample, 1 if wrong at the end).

and, for a method with a decision output (pft's :mod:`pft.decision`, TEASER), the
decided label after every sample (None before the decision):

``decided``  % of test motions with a decision;
``dec_early`` mean % of the motion seen at the decision, over decided motions;
``dec_acc``   % of decisions that are right;
``dec_err``   commitment errors: % of test motions decided wrong.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from benchmarks.report import Table

COLUMNS = ("settle %", "decided %", "dec_early %", "dec_acc %", "dec_err %")


def settle(labels: Sequence[str], truth: str) -> float:
    """Fraction (0..1) of the motion after which ``labels`` stay ``truth`` to the end."""
    wrong = np.flatnonzero(np.asarray(labels, dtype=object) != truth)
    return 0.0 if len(wrong) == 0 else float(wrong[-1] + 1) / len(labels)


def first_decision(decided: Sequence[str | None]) -> tuple[str | None, float]:
    """The decided label and the fraction (0..1] of the motion seen when it was decided; (None, nan)."""
    for i, label in enumerate(decided):
        if label is not None:
            return label, (i + 1) / len(decided)
    return None, float("nan")


def summary(truths: Sequence[str], labels: Sequence[Sequence[str]],
            decided: Sequence[Sequence[str | None] | None]) -> dict[str, float | None]:
    """JSON figures (%) over test motions: ``settle``, and with decisions ``decided``, ``dec_early``,
    ``dec_acc``, ``dec_err`` (None for a method without a decision output)."""
    out: dict[str, float | None] = {"settle": 100.0 * float(np.mean([settle(l, t) for l, t in zip(labels, truths)]))}
    if any(d is None for d in decided):
        return {**out, "decided": None, "dec_early": None, "dec_acc": None, "dec_err": None}
    firsts = [first_decision(d) for d in decided]
    made = [(label, f, t) for (label, f), t in zip(firsts, truths) if label is not None]
    right = sum(label == t for label, _, t in made)
    out["decided"] = 100.0 * len(made) / len(truths)
    out["dec_early"] = 100.0 * float(np.mean([f for _, f, _ in made])) if made else None
    out["dec_acc"] = 100.0 * right / len(made) if made else None
    out["dec_err"] = 100.0 * (len(made) - right) / len(truths)
    return out


def table(title: str, rows: dict[str, dict]) -> Table:
    """One row per method of :func:`summary` figures ("-" where a method has no decision output)."""
    out = Table(title, ["method", *COLUMNS])
    for method, s in rows.items():
        out.add(method, *[("-" if s[k] is None else s[k]) for k in ("settle", "decided", "dec_early", "dec_acc",
                                                                      "dec_err")])
    return out
