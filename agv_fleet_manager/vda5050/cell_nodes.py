"""The plant's cells as VDA 5050 nodes, and a route command as base and horizon (pure).

The planner's world is cells (0.5 m apart on the paper plant, ``speed · dt``); plant nodes are
10 m apart. So every cell is a VDA 5050 node: a cell on a plant node is that node (its id),
a cell inside a lane is ``<u>~<v>@<k>``, the ``k``-th cell from ``u`` on the physical lane
``u``-``v`` (``n1_0~n2_0@3``: 1.5 m from ``n1_0`` towards ``n2_0``), at the cell's position on
one map. An edge joins two consecutive cells (``<from>-<to>``, :class:`~.orders.Route`'s
default). Releasing up to a cell is then releasing exactly what the plan allows.

:meth:`CellNodes.path` turns a route command (timed waypoints, "be at waypoint k's cell at
its stamp") into a :class:`CommandPath`: its distinct cells with the time the plan has the
AGV arrive at each, the last cell it reaches by the end of the planning period (the end of
the base), and an edge speed limit wherever the plan takes longer over an edge than the
vehicle would at full speed (a vehicle drives its base without a clock: the limit makes it
arrive no earlier than planned).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from ..control.messages import EPS_T, CommandSpec
from ..core.cells import CellGraph, CellId
from .orders import Route, RouteNode

__all__ = ["CellNodes", "CommandPath", "PathStep"]


@dataclass(frozen=True)
class PathStep:
    """A cell of a command's path and when the plan has the AGV arrive there (s; the
    command's first waypoint stamp for the first cell)."""

    cell: CellId
    arrive_s: float


@dataclass(frozen=True)
class CommandPath:
    """A route command as a path of distinct cells (see the module doc).

    Attributes:
        steps: the cells in driving order (one when the plan holds).
        base_end: index into ``steps`` of the last cell reached by ``stamp_s + period``.
        limits_mps: path edge index (``steps[i]`` to ``steps[i + 1]``) -> speed limit (m/s),
            only where the plan is slower than the vehicle's speed.
        lengths_m: the length of each path edge.
    """

    agv_id: str
    plan_id: int
    stamp_s: float
    steps: tuple[PathStep, ...]
    base_end: int
    speed_mps: float
    limits_mps: dict[int, float] = field(default_factory=dict)
    lengths_m: tuple[float, ...] = ()

    @property
    def cells(self) -> tuple[CellId, ...]:
        return tuple(s.cell for s in self.steps)

    def index(self, cell: CellId) -> int | None:
        """Where ``cell`` is on the path (None: not on it)."""
        for i, s in enumerate(self.steps):
            if s.cell == cell:
                return i
        return None

    def full_speed_s(self, j: int) -> float:
        """Time (s) from the first cell to ``steps[j]`` at the vehicle's speed."""
        return sum(self.lengths_m[:j]) / self.speed_mps

    def on_time(self, j: int) -> bool:
        """Whether the plan has the AGV reach ``steps[j]`` as soon as full speed allows (to
        half a cell's time): a vehicle that drives there without stopping is then not early."""
        cell_time = (self.lengths_m[0] if self.lengths_m else 0.0) / self.speed_mps
        late = self.steps[j].arrive_s - self.stamp_s - self.full_speed_s(j)
        return late <= 0.5 * cell_time + EPS_T

    def start_s(self, j: int) -> float:
        """When a vehicle at the first cell must set off at full speed to reach ``steps[j]``
        at the planned time."""
        return self.steps[j].arrive_s - self.full_speed_s(j)


class CellNodes:
    """Cells of ``cells`` as VDA 5050 nodes on map ``map_id`` (see the module doc)."""

    def __init__(self, cells: CellGraph, map_id: str) -> None:
        if not isinstance(map_id, str) or not map_id:
            raise ValueError(f"map_id must be a non-empty string, got {map_id!r}")
        self.cells = cells
        self.map_id = map_id
        names = []
        for loc in cells.locations:
            if loc.v is None:
                names.append(str(loc.u))
            else:
                names.append(f"{loc.u}~{loc.v}@{int(round(loc.offset_m / cells.cell_length_m))}")
        self._names = tuple(names)
        self._cell = {n: c for c, n in enumerate(names)}
        if len(self._cell) != len(names):
            raise ValueError("two cells would get the same VDA 5050 node id; plant node ids "
                             "must not contain '~' or '@'")

    def node_id(self, cell: CellId) -> str:
        return self._names[cell]

    def cell(self, node_id: str) -> CellId | None:
        """The cell of VDA 5050 node ``node_id`` (None: not a node of this plant)."""
        return self._cell.get(node_id)

    def xy(self, cell: CellId) -> tuple[float, float]:
        return float(self.cells.xy[cell, 0]), float(self.cells.xy[cell, 1])

    def route(self, cells) -> Route:
        """The :class:`~.orders.Route` through ``cells`` (consecutive cells one lane step
        apart)."""
        return Route(tuple(RouteNode(self.node_id(c), *self.xy(c), self.map_id) for c in cells))

    def lane_of(self, cell: CellId, x_m: float, y_m: float) -> tuple[str, str, float]:
        """(from, to, offset from ``from`` in m) of the lane ``cell`` lies inside, in a
        direction it may be driven; ('', '', 0) on a plant node."""
        loc = self.cells.locations[cell]
        if loc.v is None:
            return "", "", 0.0
        u, v = loc.u, loc.v
        if (u, v) not in self.cells.lane_cells:
            u, v = v, u
        ux, uy = self.cells.plant.xy(u)
        return str(u), str(v), float(math.hypot(x_m - ux, y_m - uy))

    def path(self, cmd: CommandSpec, period_s: float, speed_mps: float) -> CommandPath:
        """``cmd`` as a :class:`CommandPath` (base: the cells reached by
        ``cmd.stamp_s + period_s``).

        Raises:
            ValueError: a cell not on this plant, stamps not increasing, or a step that is not
                one cell along a lane in its direction (the message names the waypoint).
        """
        wps = cmd.waypoints
        if not wps:
            raise ValueError(f"route command {cmd.plan_id} for {cmd.agv_id} has no waypoints; "
                             "a hold needs the AGV's cell as waypoint 0")
        n = self.cells.num_cells
        for k, w in enumerate(wps):
            if not 0 <= w.cell < n:
                raise ValueError(f"waypoint {k}: cell {w.cell} is not on this plant "
                                 f"(0..{n - 1}); is the planner on the same plant file?")
        steps = [PathStep(wps[0].cell, wps[0].stamp_s)]
        for k, (a, b) in enumerate(zip(wps, wps[1:])):
            if b.stamp_s <= a.stamp_s:
                raise ValueError(f"waypoint stamps {k} and {k + 1} are not increasing")
            if a.cell == b.cell:
                continue
            if (a.cell, b.cell) not in self.cells.directed_moves:
                raise ValueError(f"waypoints {k}->{k + 1}: cell {a.cell} -> {b.cell} is not one "
                                 "cell along a lane in its direction")
            steps.append(PathStep(b.cell, b.stamp_s))
        xy = self.cells.xy
        lengths = tuple(float(math.hypot(*(xy[q.cell] - xy[p.cell])))
                        for p, q in zip(steps, steps[1:]))
        limits = {}
        for i, (p, q) in enumerate(zip(steps, steps[1:])):
            need = lengths[i] / (q.arrive_s - p.arrive_s)
            if need < speed_mps * (1 - 1e-3):
                limits[i] = need
        end = cmd.stamp_s + period_s + EPS_T
        base_end = max(i for i, s in enumerate(steps) if i == 0 or s.arrive_s <= end)
        return CommandPath(cmd.agv_id, cmd.plan_id, cmd.stamp_s, tuple(steps), base_end,
                           float(speed_mps), limits, lengths)
