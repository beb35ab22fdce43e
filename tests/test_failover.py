"""Recognizers that share robots (services.pool) and take over from each other, and the kill -9 probes of
`pft bench reliability` (short versions): real processes and sessions on loopback, multicast off."""

from __future__ import annotations

import time

import pytest

from benchmarks.reliability_cluster import failover, kill_recognizer, kill_router
from benchmarks.reliability_soak import soak
from services.assignment import assign
from services.harness import free_port, wait_until
from services.pool import Pool
from services.session import ZenohOptions, open_session

ROBOTS = [f"r{i}" for i in range(30)]


@pytest.fixture
def sessions():
    hub = f"tcp/127.0.0.1:{free_port()}"
    router = open_session(ZenohOptions(mode="router", listen=(hub,)))
    members = [open_session(ZenohOptions(mode="client", connect=(hub,))) for _ in range(3)]
    yield members
    for s in members:
        s.close()
    router.close()


def test_pool_members_split_the_robots_and_take_over_from_a_leaver(sessions):
    moves = {i: [] for i in range(3)}
    pools = [Pool(s, f"p{i}", lambda g, l, i=i: moves[i].append((sorted(g), sorted(l)))) for i, s in enumerate(sessions)]
    for p in pools:
        p.join()
    wait_until(lambda: all(len(p.live()) == 3 for p in pools), 5, "three members")
    owners = {r: [i for i, p in enumerate(pools) if p.owns(r)] for r in ROBOTS}
    assert all(len(o) == 1 for o in owners.values())
    assert {r: f"p{o[0]}" for r, o in owners.items()} == assign(ROBOTS, ["p0", "p1", "p2"])
    lost = [r for r, o in owners.items() if o == [0]]
    for m in moves.values():
        m.clear()
    pools[0].leave()
    wait_until(lambda: all(p.live() == ("p1", "p2") for p in pools[1:]), 5, "the leave")
    after = {r: [i for i, p in enumerate(pools[1:], 1) if p.owns(r)] for r in ROBOTS}
    assert all(len(o) == 1 for o in after.values())
    assert all(after[r] == owners[r] for r in ROBOTS if r not in lost)   # only the leaver's robots move
    gained = sorted(r for i in (1, 2) for g, _ in moves[i] for r in g)
    assert gained == sorted(lost)
    for p in pools[1:]:
        p.leave()


def test_a_member_not_yet_joined_serves_only_when_alone(sessions):
    lost = []
    alone = Pool(sessions[0], "solo", lambda g, l: lost.extend(l), handover_s=0.3)
    assert all(alone.owns(r) for r in ROBOTS)   # alone and not joined yet: it serves every robot
    alone.join()
    assert all(alone.owns(r) for r in ROBOTS)
    other = Pool(sessions[1], "late", lambda g, l: None)
    wait_until(lambda: other.live() == ("late", "solo"), 5, "the joined member")
    assert not any(other.owns(r) for r in ROBOTS)   # it leaves the robots to the one that serves
    other.join()
    wait_until(lambda: alone.live() == ("late", "solo"), 5, "the join")
    taken = sorted(r for r in ROBOTS if other.owns(r))
    assert taken and all(alone.owns(r) for r in ROBOTS) and not lost   # the handover: both serve them a while
    time.sleep(0.35)
    assert taken == sorted(r for r in ROBOTS if not alone.owns(r)) == sorted(lost)
    alone.leave()
    other.leave()


def test_a_member_that_served_alone_reports_its_robots_as_gained_when_it_joins_beside_others(sessions):
    gained = []
    late = Pool(sessions[0], "late", lambda g, l: gained.extend(g))   # as a restarted recognizer that saw no one
    assert all(late.owns(r) for r in ROBOTS)
    others = [Pool(s, f"p{i}", lambda g, l: None) for i, s in enumerate(sessions[1:], 1)]
    for p in others:
        p.join()
    wait_until(lambda: late.live() == ("late", "p1", "p2"), 5, "the others")
    assert not any(late.owns(r) for r in ROBOTS)   # not joined: the others serve
    late.join()
    mine = sorted(r for r in ROBOTS if late.owns(r))
    assert mine and sorted(gained) == mine   # an explicit episode run elsewhere restarts on each of them
    for p in (late, *others):
        p.leave()


@pytest.mark.parametrize("explicit", [False, True], ids=["automatic", "explicit"])
def test_three_recognizers_ten_robots_one_killed(explicit):
    result = failover(recognizers=3, robots=10, before_s=1.5, after_s=3.0, explicit=explicit)
    assert result["moved"] > 0
    assert result["moved_within_s"] is not None and result["moved_within_s"] <= 2.0
    assert result["unanswered_samples_after_move"] == 0, result


@pytest.mark.parametrize("probe", [kill_router, lambda **kw: kill_recognizer(recognizers=2, **kw),
                                   lambda **kw: kill_recognizer(recognizers=1, **kw)],
                         ids=["router", "recognizer", "lone recognizer"])
def test_likelihoods_resume_within_two_seconds_of_a_kill(probe):
    result = probe(before_s=1.0, after_s=3.0)
    assert result["restarts"] == 1
    assert result["resume_s"] is not None and result["resume_s"] <= 2.0
    assert result["resume_task_s"] is not None and result["resume_task_s"] <= 2.0
    assert result["unanswered_after_resume"] == 0, result


def test_a_short_soak_drops_nothing():
    result = soak(robots=2, rate=200.0, minutes=0.2)
    assert result["dropped"] == 0 and result["missed_states"] == 0 and result["recognizers"] == 2
    assert result["same_processes"] and result["sent"] >= 2 * 200 * 12 * 0.9
    assert result["rss_growth_fraction"] < 0.2
    hops = result["hops"]   # every sample counted at each hop, none lost on the way in or back
    assert hops["sent"] == hops["taken"] >= hops["answered"] == hops["answers_received"] > 0
    assert hops["lost_to_recognizers"] == hops["lost_from_recognizers"] == 0
    assert result["cpu_us_per_sample"] > 0 and result["cores_needed"] == pytest.approx(
        result["cpu_us_per_sample"] * 2 * 200 / 1e6, abs=0.01)
