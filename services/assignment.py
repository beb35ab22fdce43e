"""Which recognizer serves which robot: rendezvous (highest random weight) hashing over the live recognizers.

Every recognizer of a pool computes the same answer from the same inputs — the
robot's name and the ids of the recognizers whose pool tokens are alive — so
they divide the robots without talking to each other and without a key
expression written by hand. When a recognizer leaves, only its robots move
(each to the recognizer with its next-highest weight); when one joins, it
takes about 1/n of the robots from the others and nothing else moves.
Pure: no Zenoh, no state.
"""

from __future__ import annotations

import hashlib
from typing import Iterable


def weight(robot: str, recognizer: str) -> int:
    """The 64-bit weight of the pair (BLAKE2b of both names: the same on every machine and Python)."""
    # NUL cannot occur in a key chunk, so distinct pairs never hash the same bytes
    digest = hashlib.blake2b(f"{recognizer}\0{robot}".encode(), digest_size=8).digest()
    return int.from_bytes(digest, "big")


def owner(robot: str, recognizers: Iterable[str]) -> str | None:
    """The id among ``recognizers`` that serves ``robot`` (ties, which need equal digests, go to the larger id);
    None when there is none."""
    best, best_key = None, None
    for rec in recognizers:
        key = (weight(robot, rec), rec)
        if best_key is None or key > best_key:
            best, best_key = rec, key
    return best


def assign(robots: Iterable[str], recognizers: Iterable[str]) -> dict[str, str]:
    """``{robot: recognizer id}`` for every robot (empty when no recognizer is alive)."""
    members = sorted(set(recognizers))
    if not members:
        return {}
    return {robot: owner(robot, members) for robot in robots}

