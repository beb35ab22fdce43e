"""Rendezvous hashing of robots over recognizers (services.assignment): agreement, balance, minimal moves."""

from __future__ import annotations

from collections import Counter

from hypothesis import given, settings
from hypothesis import strategies as st

from services.assignment import assign, owner, weight

NAMES = st.text(alphabet="abcdefghijklmnopqrstuvwxyz0123456789_-.", min_size=1, max_size=20)
ROBOTS = [f"wam{i}" for i in range(1000)]


def test_weight_is_stable_across_processes():
    # a fixed digest: every machine of the network must compute the same owner
    assert weight("wam1", "rec-a") == weight("wam1", "rec-a")
    assert weight("wam1", "rec-a") != weight("wam1", "rec-b")
    assert weight("wam1", "rec-a") == int.from_bytes(
        __import__("hashlib").blake2b(b"rec-a\0wam1", digest_size=8).digest(), "big")


def test_no_recognizer_owns_nothing():
    assert owner("wam1", []) is None
    assert assign(["wam1"], []) == {}


@given(st.lists(NAMES, min_size=1, max_size=8, unique=True), NAMES)
@settings(max_examples=200, deadline=None)
def test_owner_does_not_depend_on_order(members, robot):
    assert owner(robot, members) == owner(robot, list(reversed(members))) == owner(robot, sorted(members))
    assert owner(robot, members) in members


def test_robots_are_spread_evenly():
    counts = Counter(assign(ROBOTS, ["a", "b", "c", "d"]).values())
    assert set(counts) == {"a", "b", "c", "d"}
    assert min(counts.values()) > 0.8 * len(ROBOTS) / 4


def _changes(robots, before, after) -> dict:
    old, new = assign(robots, before), assign(robots, after)
    return {r: (old[r], new[r]) for r in robots if old[r] != new[r]}


@given(st.lists(NAMES, min_size=2, max_size=6, unique=True), st.data())
@settings(max_examples=100, deadline=None)
def test_only_the_leavers_robots_move(members, data):
    gone = data.draw(st.sampled_from(members))
    rest = [m for m in members if m != gone]
    before = assign(ROBOTS[:100], members)
    changes = _changes(ROBOTS[:100], members, rest)
    assert set(changes) == {r for r, o in before.items() if o == gone}
    assert all(old == gone and new in rest for old, new in changes.values())


def test_a_joiner_takes_robots_only_for_itself():
    changes = _changes(ROBOTS, ["a", "b"], ["a", "b", "c"])
    assert changes and all(new == "c" for _, new in changes.values())
    assert 0.2 < len(changes) / len(ROBOTS) < 0.45
