"""The offer policy: a confident label held for ``hold_s`` is offered, and withdrawn when it stops being one."""

import math

import pytest

from pft.offer import Offer, OfferPolicy, posterior


def _feed(policy, t, probs, progress, decided=None):
    loglik = {k: (math.log(v) if v > 0 else -math.inf) for k, v in probs.items()}
    return policy.update(t, loglik, progress, {k: int(100 * p) for k, p in progress.items()}, decided)


def test_posterior_is_a_softmax_that_keeps_minus_infinity_at_zero():
    p = posterior({"a": 0.0, "b": math.log(3.0), "c": -math.inf})
    assert p["a"] == pytest.approx(0.25) and p["b"] == pytest.approx(0.75) and p["c"] == 0.0
    assert posterior({"a": -math.inf, "b": -math.inf}) == {"a": 0.0, "b": 0.0}


def test_a_confident_label_is_offered_only_after_the_hold():
    policy = OfferPolicy(margin=0.5, min_progress=0.1, hold_s=0.3)
    probs, progress = {"pour": 0.9, "stir": 0.05, "unknown": 0.05}, {"pour": 0.4, "stir": 0.2}
    assert _feed(policy, 1.0, probs, progress) is None
    assert _feed(policy, 1.2, probs, progress) is None
    offer = _feed(policy, 1.31, probs, progress)
    assert isinstance(offer, Offer) and offer.label == "pour" and offer.since == pytest.approx(1.31)
    assert offer.margin == pytest.approx(0.85) and offer.matched == 40
    assert _feed(policy, 1.5, probs, progress).since == pytest.approx(1.31)


def test_a_flicker_restarts_the_hold_and_withdraws_the_offer():
    policy = OfferPolicy(margin=0.5, hold_s=0.2)
    good, progress = {"pour": 0.9, "stir": 0.1}, {"pour": 0.5, "stir": 0.5}
    _feed(policy, 0.0, good, progress)
    assert _feed(policy, 0.25, good, progress) is not None
    assert _feed(policy, 0.3, {"pour": 0.6, "stir": 0.4}, progress) is None   # lead 0.2 < margin
    assert policy.offer is None
    assert _feed(policy, 0.35, good, progress) is None                         # the hold starts again
    assert _feed(policy, 0.56, good, progress) is not None


def test_no_offer_for_unknown_too_early_or_too_late():
    policy = OfferPolicy(margin=0.1, min_progress=0.2, max_progress=0.9, hold_s=0.0)
    assert _feed(policy, 0.0, {"pour": 0.05, "unknown": 0.95}, {"pour": 0.5}) is None
    assert _feed(policy, 0.1, {"pour": 0.95, "unknown": 0.05}, {"pour": 0.1}) is None
    assert _feed(policy, 0.2, {"pour": 0.95, "unknown": 0.05}, {"pour": 0.95}) is None
    assert _feed(policy, 0.3, {"pour": 0.95, "unknown": 0.05}, {"pour": 0.5}).label == "pour"


def test_the_recognizers_decision_replaces_the_margin_when_given():
    policy = OfferPolicy(margin=0.9, hold_s=0.0)
    probs, progress = {"pour": 0.6, "stir": 0.4}, {"pour": 0.5, "stir": 0.5}
    assert _feed(policy, 0.0, probs, progress) is None
    assert _feed(policy, 0.1, probs, progress, decided=True).label == "pour"
    assert _feed(policy, 0.2, {"pour": 0.99, "stir": 0.01}, progress, decided=False) is None


@pytest.mark.parametrize("kwargs, field", [({"margin": 1.5}, "margin"), ({"min_progress": 0.8, "max_progress": 0.5},
                                                                          "min_progress"),
                                           ({"hold_s": math.nan}, "hold_s")])
def test_bad_thresholds_name_the_field(kwargs, field):
    with pytest.raises(ValueError, match=field):
        OfferPolicy(**kwargs)
