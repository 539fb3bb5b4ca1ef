"""The task board (issue 15 item 3, issue 16 item 4): every submission answered once, every
transition legal and published, illegal ones refused with a reason, idempotent resubmission,
cancellation in every state, bounded memory, 10 000 tasks at once.

The legal transitions are written out here again from the issue (not imported), and event
streams are checked by replaying them against that table."""

from __future__ import annotations

import random
import threading

import pytest

from agv_fleet_manager.control.messages import TaskSpec
from agv_fleet_manager.control.task_board import (
    BoardLimits,
    TaskBoard,
    TaskCatalog,
    TaskState,
    TransitionError,
    UnknownTaskError,
)

S = TaskState
A, R, G, X, D, F, C = ("accepted", "rejected", "assigned", "active", "done", "failed",
                       "cancelled")
#: the lifecycle of the issue: from -> allowed next states (requeue: back to accepted)
EXPECTED = {A: {G, F, C}, G: {X, F, C, A}, X: {D, F, C, A}, D: set(), F: set(), C: set()}
FINAL_NAMES = {R, D, F, C}
AGVS = [f"agv{i}" for i in range(4)]
CATALOG = TaskCatalog(frozenset({"in", "out", "s1", "s2"}), frozenset({"loop1"}),
                      frozenset(AGVS))


def order(tid: str, *stations: str) -> TaskSpec:
    return TaskSpec(tid, "", stations or ("in", "out"), loop=False)


def replay(events) -> dict[str, str]:
    """Each task's last state from the event stream; fails on an illegal sequence."""
    state: dict[str, str] = {}
    for ev in events:
        s = str(ev.state)
        if ev.reason.startswith("duplicate:"):
            assert state[ev.task_id] == s, ev  # an answer, not a transition
            continue
        if ev.reason.startswith("duplicate id:"):
            assert s == R and state[ev.task_id] != R, ev  # the existing task is unchanged
            continue
        prev = state.get(ev.task_id)
        if prev is None or prev == R:
            assert s in (A, R), f"first event of {ev.task_id} is {s}"
        else:
            assert s in EXPECTED[prev], f"{ev.task_id}: {prev} -> {s} is not legal"
        state[ev.task_id] = s
    return state


def to_state(board: TaskBoard, tid: str, target: str) -> None:
    """Submit ``tid`` and drive it to ``target`` by the shortest legal path."""
    assert board.submit(order(tid), 0.0).state == A
    path = {A: [], G: [G], X: [G, X], D: [G, X, D], F: [F], C: [C]}[target]
    for s in path:
        step(board, tid, s)
    assert board.get(tid).state == target


def step(board: TaskBoard, tid: str, target: str):
    return {G: lambda: board.assign(tid, "agv0", 1.0), X: lambda: board.start(tid, 2.0),
            D: lambda: board.finish(tid, 3.0), F: lambda: board.fail(tid, "broken", 3.0),
            C: lambda: board.cancel(tid, 3.0), A: lambda: board.requeue(tid, "gave up", 3.0),
            }[target]()


@pytest.mark.parametrize("start", [A, G, X, D, F, C])
@pytest.mark.parametrize("target", [A, G, X, D, F, C])
def test_every_transition_is_legal_or_refused_with_a_reason(start, target):
    board = TaskBoard(CATALOG)
    to_state(board, "t", start)
    board.drain_events()
    if target in EXPECTED[start]:
        ev = step(board, "t", target)
        assert ev.state == target and board.get("t").state == target
        assert board.drain_events() == [ev]
    else:
        with pytest.raises(TransitionError, match=f"is {start}; it cannot become {target}"):
            step(board, "t", target)
        assert board.get("t").state == start  # unchanged
        assert board.drain_events() == []


def test_random_operations_give_legal_event_streams_and_consistent_counts():
    rng = random.Random(3)
    board = TaskBoard(CATALOG, BoardLimits(keep_final=10_000))
    ids = [f"t{i}" for i in range(60)]
    refused = 0
    for k in range(3000):
        tid = rng.choice(ids)
        op = rng.choice([A, G, X, D, F, C, "requeue"])
        try:
            if op == A:
                board.submit(order(tid), k)
            elif op == G:
                board.assign(tid, rng.choice(AGVS), k)
            elif op == "requeue":
                board.requeue(tid, "test", k)
            else:
                step(board, tid, op)
        except TransitionError:
            refused += 1
    state = replay(board.drain_events())
    assert refused > 0
    kept = {t: s for t, s in state.items() if s != R}
    counts = board.counts()
    for s in (A, G, X, D, F, C):
        assert counts[S(s)] == sum(v == s for v in kept.values()), s
    for t, s in kept.items():
        assert board.get(t).state == s
    held = [board.get(t).agv_id for t, s in kept.items() if s in (G, X)]
    assert len(held) == len(set(held))  # one task per AGV at most
    assert board.busy_agvs() == frozenset(held)


def test_ten_thousand_tasks_at_once_are_all_answered():
    board = TaskBoard(CATALOG)
    specs = [order(f"t{i:05d}", "in" if i % 2 else "s1", "out") for i in range(10_000)]
    specs[17] = order("t00017", "nowhere")  # one bad among them
    answers = board.submit_many(specs, 0.0)
    assert len(answers) == 10_000
    assert [a.task_id for a in answers] == [s.task_id for s in specs]
    assert sum(a.state == A for a in answers) == 9_999
    assert answers[17].state == R and "'nowhere'" in answers[17].reason
    assert board.drain_events() == answers
    assert [r.task_id for r in board.queued_orders()] == [s.task_id for s in specs if
                                                         s.task_id != "t00017"]


def test_ten_thousand_tasks_from_eight_threads_none_lost():
    board = TaskBoard(CATALOG)
    answers: list = []
    lock = threading.Lock()

    def send(k):
        got = [board.submit(order(f"w{k}-{i}"), 0.0) for i in range(1250)]
        with lock:
            answers.extend(got)

    threads = [threading.Thread(target=send, args=(k,)) for k in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=60)
    assert len(answers) == 10_000 and all(a.state == A for a in answers)
    assert len({a.task_id for a in answers}) == 10_000
    assert board.counts()[S.ACCEPTED] == 10_000
    assert len(board.drain_events()) == 10_000


def test_resubmitting_the_same_task_is_idempotent():
    board = TaskBoard(CATALOG)
    assert board.submit(order("t"), 0.0).state == A
    again = board.submit(order("t"), 1.0)
    assert again.state == A and again.reason.startswith("duplicate:")
    assert len(board.queued_orders()) == 1
    board.assign("t", "agv1", 2.0)
    again = board.submit(order("t"), 3.0)
    assert (again.state, again.agv_id) == (G, "agv1") and "duplicate" in again.reason
    other = board.submit(order("t", "s1", "s2"), 4.0)
    assert other.state == R and "already used by a different task" in other.reason
    assert board.get("t").state == G and board.get("t").spec == order("t")
    assert board.rejections == 1
    replay(board.drain_events())


def test_a_rejected_id_is_free_for_the_corrected_task():
    board = TaskBoard(CATALOG)
    assert board.submit(order("t", "in", "nowhere"), 0.0).state == R
    assert board.get("t") is None
    assert board.submit(order("t", "in", "out"), 1.0).state == A


@pytest.mark.parametrize("spec, words", [
    (TaskSpec("t", "", ("in", "mars"), loop=False), ["unknown station", "'mars'", "'in'"]),
    (TaskSpec("t", "agv9", ("in",)), ["unknown AGV", "'agv9'", "agv0"]),
    (TaskSpec("t", "agv0", route="ring"), ["unknown route", "'ring'", "loop1"]),
    (TaskSpec("", "", ("in",), loop=False), ["malformed", "task_id"]),
    (TaskSpec("t", "", ("in", 3), loop=False), ["malformed", "stations"]),
    (TaskSpec("t", "agv0", ("in",), route="loop1"), ["malformed", "both route and stations"]),
    (TaskSpec("t", "agv0"), ["malformed", "neither route nor stations"]),
    (TaskSpec("t", "agv0", ("in",), loop="yes"), ["malformed", "loop"]),
    (TaskSpec("t", "", ("in", "out"), loop=True), ["loop = true without agv_id", "loop false"]),
    (TaskSpec("t", "", route="loop1", loop=False), ["without agv_id", "name the AGV"]),
])
def test_rejections_name_the_bad_value_and_the_fix(spec, words):
    ev = TaskBoard(CATALOG).submit(spec, 0.0)
    assert ev.state == R
    for w in words:
        assert w in ev.reason


def test_valid_tasks_of_every_kind_are_accepted():
    board = TaskBoard(CATALOG)
    for spec in (TaskSpec("a", "agv0", route="loop1"), TaskSpec("b", "agv1", ("in", "out")),
                 TaskSpec("c", "", ["s1", "s2"], loop=False), order("d", "s1")):
        assert board.submit(spec, 0.0).state == A, spec
    assert [r.task_id for r in board.queued_direct()] == ["a", "b"]
    assert [r.task_id for r in board.queued_orders()] == ["c", "d"]
    with pytest.raises(TypeError, match="TaskSpec"):
        board.submit({"task_id": "x"}, 0.0)


@pytest.mark.parametrize("start", [A, G, X])
def test_cancel_in_every_non_final_state_frees_the_agv(start):
    board = TaskBoard(CATALOG)
    to_state(board, "t", start)
    ev = board.cancel("t", 5.0, reason="operator")
    assert (ev.state, ev.reason, ev.stamp_s) == (C, "operator", 5.0)
    assert ev.agv_id == ("agv0" if start != A else "")
    assert board.held_by("agv0") is None and not board.queued_orders()
    with pytest.raises(TransitionError, match="is cancelled"):
        board.cancel("t", 6.0)
    with pytest.raises(UnknownTaskError, match="'nope'"):
        board.cancel("nope", 6.0)


def test_an_agv_holds_one_task_and_a_task_naming_an_agv_goes_only_to_it():
    board = TaskBoard(CATALOG)
    board.submit(order("a"), 0.0)
    board.submit(order("b"), 0.0)
    board.submit(TaskSpec("c", "agv2", ("in",)), 0.0)
    board.assign("a", "agv0", 1.0)
    with pytest.raises(TransitionError, match="already holds task 'a'"):
        board.assign("b", "agv0", 1.0)
    with pytest.raises(TransitionError, match="names AGV 'agv2'"):
        board.assign("c", "agv1", 1.0)
    with pytest.raises(TransitionError, match="unknown AGV 'agv7'"):
        board.assign("b", "agv7", 1.0)
    board.assign("c", "agv2", 1.0)
    with pytest.raises(TransitionError, match="only transport orders"):
        board.requeue("c", "x", 2.0)
    assert board.get("b").state == A


def test_a_requeued_order_keeps_its_age():
    board = TaskBoard(CATALOG)
    for t in ("old", "mid", "new"):
        board.submit(order(t), 0.0)
    board.assign("old", "agv0", 1.0)
    board.start("old", 1.0)
    ev = board.requeue("old", "AGV broke before the pickup", 2.0)
    assert ev.state == A and ev.agv_id == "agv0" and "requeued" in ev.reason
    assert [r.task_id for r in board.queued_orders()] == ["old", "mid", "new"]
    assert board.get("old").agv_id == "" and board.held_by("agv0") is None


def test_final_tasks_are_forgotten_by_number_and_by_age():
    board = TaskBoard(CATALOG, BoardLimits(keep_final=5, keep_final_s=100.0))
    for i in range(20):
        tid = f"t{i}"
        board.submit(order(tid), float(i))
        board.cancel(tid, float(i))
    board.submit(order("open"), 0.0)
    assert len([i for i in range(20) if board.get(f"t{i}")]) == 5
    assert [board.get(f"t{i}") is not None for i in range(15, 20)] == [True] * 5
    assert board.submit(order("t0", "s1"), 30.0).state == A  # its id is free again
    board.tick(200.0)
    assert all(board.get(f"t{i}") is None for i in range(1, 20))
    assert board.get("open").state == A and board.get("t0").state == A  # never forgotten
    assert board.counts()[S.CANCELLED] == 0


def test_a_held_task_fails_when_its_agv_is_unavailable_too_long():
    board = TaskBoard(CATALOG, BoardLimits(agv_lost_after_s=10.0))
    to_state(board, "t", X)
    assert board.tick(0.0, {"agv0": "state 3.0 s old"}) == []
    assert board.tick(5.0, {}) == []  # back: the clock starts again
    assert board.tick(6.0, {"agv0": "bad input: off_plant"}) == []
    assert board.tick(15.9, {"agv0": "bad input: off_plant"}) == []
    (ev,) = board.tick(16.0, {"agv0": "bad input: off_plant"})
    assert ev.state == F and ev.agv_id == "agv0"
    assert "'agv0' unavailable for 10.0 s" in ev.reason and "off_plant" in ev.reason
    assert board.held_by("agv0") is None


def test_an_active_task_fails_after_the_active_timeout():
    board = TaskBoard(CATALOG, BoardLimits(active_timeout_s=50.0))
    to_state(board, "t", X)  # active since 2.0
    assert board.tick(51.0) == []
    (ev,) = board.tick(52.0)
    assert ev.state == F and "active_timeout_s 50.0" in ev.reason


def test_without_outbox_events_are_only_returned():
    board = TaskBoard(CATALOG, outbox=False)
    assert board.submit(order("t"), 0.0).state == A
    assert board.drain_events() == []


@pytest.mark.parametrize("kw", [{"keep_final": -1}, {"keep_final": 2.5},
                                {"keep_final_s": float("nan")}, {"agv_lost_after_s": -1},
                                {"active_timeout_s": "10"}])
def test_limits_are_checked(kw):
    with pytest.raises(ValueError, match=next(iter(kw))):
        BoardLimits(**kw)


def test_fail_needs_a_reason():
    board = TaskBoard(CATALOG)
    board.submit(order("t"), 0.0)
    with pytest.raises(ValueError, match="reason"):
        board.fail("t", "", 1.0)
