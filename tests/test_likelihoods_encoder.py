"""services/likelihoods_encoder.py: the recognizer's likelihoods payloads, byte-equal to the schema's encoding."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from pft.decision import Decision
from services import schema
from services.likelihoods_encoder import LikelihoodsEncoder


def test_likelihoods_encoder_from_arrays():
    enc = LikelihoodsEncoder(("pour", "stir"))
    data = enc.encode("wam1", 3, 17, 12.5, np.array([-12.0, -np.inf]), -30.0, "pour", np.array([9, 0]),
                      np.array([20, 10]), 0.0004)
    doc = json.loads(data)
    assert doc["loglik"] == {"pour": -12.0, "stir": None, "unknown": -30.0}
    assert doc["progress"] == {"pour": 0.5, "stir": 0.1} and doc["matched"] == {"pour": 9, "stir": 0}
    back = schema.decode(data, schema.LikelihoodsMessage)
    assert back.loglik["stir"] == -math.inf and back.best == "pour" and back.seq == 17 and back.episode == 3


@pytest.mark.parametrize("labels", [("pour", "stir", "wipe"), ('say "hi"', "back\\slash", "bell\x07")])
def test_likelihoods_encoder_writes_the_messages_json(labels):
    enc, rng = LikelihoodsEncoder(labels), np.random.default_rng(3)
    for decision in (None, Decision(False, None, None), Decision(True, labels[1], 0.25)):
        ll, n_star, lengths = rng.normal(size=3) * 50, rng.integers(0, 20, 3), rng.integers(20, 40, 3)
        ll[2] = -np.inf
        data = enc.encode("wam1", 2, 9, 0.5, ll, -7.5, labels[0], n_star, lengths, 1e-4, decision)
        message = schema.LikelihoodsMessage(
            "wam1", 2, 9, 0.5, {**dict(zip(labels, ll.tolist())), "unknown": -7.5}, labels[0],
            dict(zip(labels, ((n_star + 1) / lengths).tolist())), dict(zip(labels, n_star.tolist())), 1e-4,
            *((decision.safe, decision.label, decision.t) if decision else ()))
        assert data == schema.encode(message)
        assert schema.decode(data, schema.LikelihoodsMessage) == message
