"""Transport orders (issue 16 item 4): the fleet manager picks the AGV. Pure: no ROS, no clock.

A transport order is a :class:`~.messages.TaskSpec` without ``agv_id``; its first station is
the pickup. Each round (:meth:`TransportAssigner.dispatch`, called by the host every cycle)
matches the queued orders of a :class:`~.task_board.TaskBoard` to the free AGVs the host
names, minimising the total travel time from each AGV to its order's pickup
(``scipy.optimize.linear_sum_assignment``; more orders than AGVs or the reverse).

Travel time is the shortest lane distance over the plant graph divided by the speed, from the
AGV's cell (inside a lane: to either end the lane's direction allows) to the pickup node:
:class:`TravelTimes`, one Dijkstra per destination node on the reversed lane graph from all
origins at once, cached for the plant's lifetime (one float per plant node per distinct
station used as a pickup or a later stop: 1000 stations on 10 000 nodes are 80 MB).

Rules (:class:`AssignmentPolicy`):

* **Age first.** Orders are offered oldest first (submission order): each pass offers the
  oldest ``ceil(window_factor x free AGVs)`` orders that some remaining free AGV can reach,
  and the matching among them is optimal; passes repeat for AGVs left over. With the default
  ``window_factor`` 1 a younger order is served before an older one only when no AGV left
  over can reach the older; ``inf`` offers every order (the pure least total travel time).
* **Unreachable pairs** are never chosen (a cost above any total of reachable pairs, then
  dropped): the matching serves as many orders as it can, then the least travel time. An
  order that no free AGV can reach stays queued; after ``unreachable_timeout_s`` of rounds
  with free AGVs that cannot reach it (rounds without free AGVs neither start nor reset that
  clock) it fails with the reason. An order whose stations are not connected in order
  fails at once.
* **Ties** are broken deterministically: rows in task order (age, then id), columns in AGV id
  order, whatever order the host lists them in.

Tasks that name their AGV are handed out in the same round, to that AGV; a task that AGV
held is cancelled ("superseded"), as :meth:`~.fleet.FleetManager.set_task` replaces it.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, replace

import numpy as np

from ..core.cells import CellGraph, CellId
from ..core.plant_model import NodeId
from .messages import TaskSpec
from .task_board import AgvId, TaskBoard, TaskEvent, TaskId

LEGS_CACHE = 100_000  # station lists whose legs are remembered as connected or not


class TravelTimes:
    """Travel time (s) along the lanes from cells to plant nodes, at ``speed_mps``.

    Args:
        cells: the discretised plant.
        speed_mps: cruise speed (m/s).
    """

    def __init__(self, cells: CellGraph, speed_mps: float):
        if isinstance(speed_mps, bool) or not isinstance(speed_mps, (int, float)) \
                or not 0 < speed_mps < math.inf:
            raise ValueError(f"speed_mps must be a number > 0, got {speed_mps!r}")
        from scipy.sparse import csr_matrix

        self.cells, self.speed_mps = cells, float(speed_mps)
        g = cells.plant.graph
        self.nodes: list[NodeId] = list(g.nodes)
        self.index = {n: i for i, n in enumerate(self.nodes)}
        u = [self.index[a] for a, _ in g.edges]
        v = [self.index[b] for _, b in g.edges]
        w = [float(d["length_m"]) for _, _, d in g.edges(data=True)]
        n = len(self.nodes)
        self._reverse = csr_matrix((w, (v, u)), shape=(n, n))  # b -> a for each lane a -> b
        self._to: dict[NodeId, np.ndarray] = {}  # node -> metres from every node to it
        self._exit_node, self._exit_m = self._exits()

    def _exits(self) -> tuple[np.ndarray, np.ndarray]:
        """Per cell the (up to two) nodes it can drive to first, and how far (m): a node cell
        itself at 0 m; a lane cell the lane's ends its direction allows."""
        g, nc = self.cells.plant.graph, self.cells.num_cells
        node = np.zeros((nc, 2), dtype=np.int64)
        dist = np.full((nc, 2), np.inf)
        for c, loc in enumerate(self.cells.locations):
            if loc.v is None:
                node[c, 0], dist[c, 0] = self.index[loc.u], 0.0
                continue
            length = float((g.edges[loc.u, loc.v] if g.has_edge(loc.u, loc.v)
                            else g.edges[loc.v, loc.u])["length_m"])
            if g.has_edge(loc.u, loc.v):
                node[c, 0], dist[c, 0] = self.index[loc.v], length - loc.offset_m
            if g.has_edge(loc.v, loc.u):
                node[c, 1], dist[c, 1] = self.index[loc.u], loc.offset_m
        return node, dist

    def _metres_to(self, targets: Sequence[NodeId]) -> np.ndarray:
        """``(len(targets), nodes)``: metres from every node to each target (inf: no path);
        the missing targets in one multi-source Dijkstra call."""
        missing = list(dict.fromkeys(t for t in targets if t not in self._to))
        unknown = [t for t in missing if t not in self.index]
        if unknown:
            raise ValueError(f"unknown plant node(s) {unknown[:5]}; give nodes of plant "
                             f"{self.cells.plant.name!r}")
        if missing:
            from scipy.sparse.csgraph import dijkstra

            d = dijkstra(self._reverse, indices=[self.index[t] for t in missing])
            self._to.update(zip(missing, np.atleast_2d(d)))
        if not targets:
            return np.empty((0, len(self.nodes)))
        return np.stack([self._to[t] for t in targets])

    def from_cells(self, origins: Sequence[CellId], targets: Sequence[NodeId]) -> np.ndarray:
        """``(len(origins), len(targets))`` travel times (s) from cells to nodes; inf where
        no lane path leads there."""
        uniq = list(dict.fromkeys(targets))
        pos = {n: i for i, n in enumerate(uniq)}
        inv = np.array([pos[n] for n in targets], dtype=np.int64)
        to = self._metres_to(uniq)  # (distinct targets, nodes)
        o = np.asarray(origins, dtype=np.int64).reshape(-1)
        best = np.full((len(o), len(uniq)), np.inf)
        for k in range(2):
            ok = np.isfinite(self._exit_m[o, k])
            if ok.any():
                via = self._exit_m[o[ok], k][:, None] + to[:, self._exit_node[o[ok], k]].T
                best[ok] = np.minimum(best[ok], via)
        return best[:, inv] / self.speed_mps

    def between(self, a: NodeId, b: NodeId) -> float:
        """Travel time (s) from node ``a`` to node ``b`` (inf: no lane path)."""
        return float(self._metres_to([b])[0, self.index[a]]) / self.speed_mps


def min_cost_matching(cost: np.ndarray) -> list[tuple[int, int]]:
    """Rows matched to columns: as many pairs with a finite cost as possible, and among those
    the least total cost (``linear_sum_assignment`` with a cost above any finite total in
    place of inf). Deterministic for a given matrix."""
    from scipy.optimize import linear_sum_assignment

    cost = np.asarray(cost, dtype=float)
    finite = np.isfinite(cost)
    if cost.size == 0 or not finite.any():
        return []
    if (cost[finite] < 0).any():
        raise ValueError("min_cost_matching takes costs >= 0 (travel times)")
    big = (float(cost[finite].max()) + 1.0) * (min(cost.shape) + 1)
    rows, cols = linear_sum_assignment(np.where(finite, cost, big))
    return [(int(r), int(c)) for r, c in zip(rows, cols) if finite[r, c]]


@dataclass(frozen=True)
class FreeAgv:
    """An AGV the host offers for an order: ``cell`` is where it would start from (where it
    stands, or where the route it is finishing ends)."""

    agv_id: AgvId
    cell: CellId


@dataclass(frozen=True)
class Order:
    """A transport order offered to the solver: its pickup node and age rank."""

    task_id: TaskId
    pickup: NodeId
    seq: int = 0  # lower is older


@dataclass(frozen=True)
class Pair:
    task_id: TaskId
    agv_id: AgvId
    travel_s: float  # from the AGV to the pickup


@dataclass(frozen=True)
class RoundResult:
    """One round of the solver: the pairs, in task order, and the offered orders no free
    AGV can reach (empty when there was no free AGV)."""

    pairs: tuple[Pair, ...]
    unreachable: tuple[TaskId, ...]

    @property
    def total_travel_s(self) -> float:
        return float(sum(p.travel_s for p in self.pairs))


@dataclass(frozen=True)
class AssignmentPolicy:
    """See the module docstring. ``window_factor`` >= 1 (inf: every order each pass);
    ``unreachable_timeout_s`` >= 0 (s, host time)."""

    window_factor: float = 1.0
    unreachable_timeout_s: float = 60.0

    def __post_init__(self):
        for name, lo in (("window_factor", 1.0), ("unreachable_timeout_s", 0.0)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not v >= lo:
                raise ValueError(f"{name} must be a number >= {lo:g}, got {v!r}")


@dataclass(frozen=True)
class Assignment:
    """Hand ``spec`` (its ``agv_id`` filled in) to AGV ``agv_id`` now; then report
    :meth:`TaskBoard.start` (or ``fail``/``requeue`` when the AGV cannot take it)."""

    task_id: TaskId
    agv_id: AgvId
    spec: TaskSpec
    travel_s: float  # to the pickup (nan for a task that named its AGV)


@dataclass(frozen=True)
class Dispatch:
    """One round's decisions: the tasks to hand out and the events to publish (also in the
    board's outbox)."""

    assignments: tuple[Assignment, ...]
    events: tuple[TaskEvent, ...]


class TransportAssigner:
    """Assigns transport orders to free AGVs round by round (see the module docstring).

    Args:
        cells: the discretised plant (its stations name the orders' nodes).
        speed_mps: cruise speed (m/s) for the travel times.
        policy: age window and unreachable timeout.
        travel: a shared :class:`TravelTimes` (default: a new one).
    """

    def __init__(self, cells: CellGraph, speed_mps: float,
                 policy: AssignmentPolicy | None = None, travel: TravelTimes | None = None):
        self.stations: Mapping[str, NodeId] = cells.plant.stations
        self.policy = policy or AssignmentPolicy()
        self.travel = travel or TravelTimes(cells, speed_mps)
        self._unreachable_since: dict[TaskId, float] = {}
        self._legs: dict[tuple[str, ...], str | None] = {}

    def solve(self, orders: Sequence[Order], agvs: Sequence[FreeAgv]) -> RoundResult:
        """One round: pairs of orders and free AGVs by the age window and least travel.

        Raises:
            ValueError: an AGV or a task id is listed twice.
        """
        orders = sorted(orders, key=lambda o: (o.seq, o.task_id))
        agvs = sorted(agvs, key=lambda a: a.agv_id)
        for what, ids in (("AGV", [a.agv_id for a in agvs]),
                          ("task", [o.task_id for o in orders])):
            if len(set(ids)) != len(ids):
                dup = sorted({i for i in ids if ids.count(i) > 1})
                raise ValueError(f"{what} id(s) {dup[:5]} listed twice; list each once")
        if not orders or not agvs:
            return RoundResult((), ())
        t = self.travel.from_cells([a.cell for a in agvs], [o.pickup for o in orders]).T
        reach = np.isfinite(t)
        unreachable = tuple(o.task_id for o, r in zip(orders, reach.any(1)) if not r)
        pairs = self._passes(t, reach)
        return RoundResult(tuple(Pair(orders[i].task_id, agvs[j].agv_id, float(t[i, j]))
                                 for i, j in sorted(pairs)), unreachable)

    def _passes(self, t: np.ndarray, reach: np.ndarray) -> list[tuple[int, int]]:
        """Matchings over the age window until no free AGV or no reachable order is left
        (or a pass matches nothing)."""
        rows = np.flatnonzero(reach.any(1))
        cols = np.arange(t.shape[1])
        pairs: list[tuple[int, int]] = []
        while len(rows) and len(cols):
            k = len(rows) if math.isinf(self.policy.window_factor) else \
                math.ceil(self.policy.window_factor * len(cols))
            window = rows[:k]
            got = min_cost_matching(t[np.ix_(window, cols)])
            if not got:
                break
            pairs += [(int(window[i]), int(cols[j])) for i, j in got]
            cols = np.setdiff1d(cols, [cols[j] for _, j in got])  # sorted: id order stays
            rows = np.setdiff1d(rows, [window[i] for i, _ in got])  # sorted: age order stays
            if len(cols) and len(rows):  # only orders a remaining AGV can reach
                rows = rows[reach[np.ix_(rows, cols)].any(1)]
        return pairs

    def legs_problem(self, stations: Sequence[str]) -> str | None:
        """Why the stations cannot be visited in order (no lane path between two in a row),
        or None. Cached per station list (at most ``LEGS_CACHE`` lists, then started anew)."""
        key = tuple(stations)
        if key not in self._legs:
            if len(self._legs) >= LEGS_CACHE:
                self._legs.clear()
            why = None
            for a, b in zip(key, key[1:]):
                na, nb = self.stations[a], self.stations[b]
                if math.isinf(self.travel.between(na, nb)):
                    why = (f"no route: no lane path from station {a!r} (node {na!r}) to "
                           f"station {b!r} (node {nb!r}); check the lane directions or the "
                           "stations' order")
                    break
            self._legs[key] = why
        return self._legs[key]

    def dispatch(self, board: TaskBoard, free: Iterable[FreeAgv], now_s: float) -> Dispatch:
        """The host's call each cycle (or when an AGV frees up, or orders arrive).

        Args:
            board: the fleet's tasks; assignments and failures are recorded on it.
            free: the AGVs that may take an order now: good, fresh, compliant, not parked for
                maintenance, without a task (the host decides); AGVs holding a task on the
                board are left out here anyway.
            now_s: host time (s).

        Returns:
            The tasks to hand to their AGVs and the events of this round.
        """
        free = list(free)
        unknown = sorted({a.agv_id for a in free} - board.catalog.agv_ids)
        if unknown:
            raise ValueError(f"free AGV(s) {unknown[:5]} are not in the board's fleet; offer "
                             "only AGVs of TaskCatalog.agv_ids")
        out: dict[AgvId, Assignment] = {}
        events: list[TaskEvent] = []
        with board.lock:
            for rec in board.queued_direct():
                agv = rec.spec.agv_id
                held = board.held_by(agv)
                if held is not None:
                    events.append(board.cancel(held.task_id, now_s, reason=(
                        f"superseded: by task {rec.task_id!r} for AGV {agv!r}")))
                    out.pop(agv, None)  # handed out in this round: not any more
                events.append(board.assign(rec.task_id, agv, now_s))
                out[agv] = Assignment(rec.task_id, agv, rec.spec, math.nan)
            busy = board.busy_agvs()
            agvs = [a for a in free if a.agv_id not in busy]
            orders: list[Order] = []
            for rec in board.queued_orders():
                why = self.legs_problem(rec.spec.stations)
                if why is not None:
                    events.append(board.fail(rec.task_id, why, now_s))
                else:
                    orders.append(Order(rec.task_id, self.stations[rec.spec.stations[0]],
                                        rec.seq))
            res = self.solve(orders, agvs)
            for p in res.pairs:
                events.append(board.assign(p.task_id, p.agv_id, now_s))
                spec = replace(board.get(p.task_id).spec, agv_id=p.agv_id)
                out[p.agv_id] = Assignment(p.task_id, p.agv_id, spec, p.travel_s)
            events += self._timeouts(board, orders, res, bool(agvs), now_s)
        return Dispatch(tuple(out.values()), tuple(events))

    def _timeouts(self, board: TaskBoard, orders: Sequence[Order], res: RoundResult,
                  had_free: bool, now_s: float) -> list[TaskEvent]:
        """Fail the orders no free AGV could reach for ``unreachable_timeout_s``."""
        since, limit, events = self._unreachable_since, self.policy.unreachable_timeout_s, []
        queued = {o.task_id: o for o in orders}
        for tid in [t for t in since if t not in queued]:
            del since[tid]  # assigned, cancelled or failed meanwhile
        if not had_free:
            return events
        lost = set(res.unreachable)
        for tid in queued:
            if tid not in lost:
                since.pop(tid, None)
                continue
            t0 = since.setdefault(tid, now_s)
            if now_s - t0 >= limit:
                del since[tid]
                pick = board.get(tid).spec.stations[0]
                events.append(board.fail(tid, (
                    f"unreachable: no free AGV could reach pickup station {pick!r} (node "
                    f"{queued[tid].pickup!r}) for {now_s - t0:.1f} s (unreachable_timeout_s "
                    f"{limit} s); check the lanes into it and which AGVs are available"),
                    now_s))
        return events
