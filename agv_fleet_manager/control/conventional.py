"""The paper's conventional baseline: rule-based intersection control with car-following.

Rules, applied every time step (DESIGN.md §1; Ohzeki et al. 2019, "conventional method"):

* one AGV in an intersection at a time: an intersection is the zone of cells within
  ``zone_radius_m`` of a node where three or more lanes meet; an AGV enters only when the zone
  is free, and only if the lane after the zone has room for it (it never blocks the box);
* AGVs on priority routes (the circumference) go first when two want the same zone, then
  the AGV that has waited longest;
* car-following: an AGV advances only if its centre stays at least the safety distance
  from every other AGV's in the plane (the planner's rule, :mod:`..core.clearance`: corners
  and crossings included), also between steps: two moves that would pass closer than that
  (rare: the plant's move cliques) are settled by holding the later one in the order below.

It produces a :class:`Plan` over the same horizon as the QUBO planner by rolling these rules
forward, so the simulator executes and validates both in the same way.
"""

from __future__ import annotations

import time

import numpy as np

from ..core.cells import CellGraph
from ..core.clearance import plane_conflicts
from ..core.types import FleetSnapshot, Plan, PlanningConfig


class ConventionalController:
    name = "conventional"

    def __init__(self, cells: CellGraph, config: PlanningConfig, zone_radius_m: float = 3.5,
                 priority_agvs: frozenset[str] = frozenset()):
        self.cells = cells
        self.config = config
        self.priority_agvs = frozenset(priority_agvs)
        c = config.cell_length_m
        zr = zone_radius_m
        if zr < 0:
            raise ValueError(f"zone_radius_m must be >= 0, got {zr}")
        self.zone_radius_cells = int(round(zr / c))
        # the block rule's stop line must lie outside the intersection zones (fleet.py)
        self.block_stop_cells = max(self.zone_radius_cells + 1,
                                    config.min_separation_cells)
        ptr, idx = cells.balls(self.zone_radius_cells)
        self.zone_of = np.full(cells.num_cells, -1, dtype=np.int64)
        self.zone_cells: list[np.ndarray] = []
        for z, node in enumerate(sorted(cells.plant.intersections())):
            nc = cells.node_cell[node]
            members = idx[ptr[nc] : ptr[nc + 1]]
            self.zone_of[members] = z
            self.zone_cells.append(members)
        self.sep = config.min_separation_cells
        self._rule = plane_conflicts(cells, config.safety_distance_m)
        # per cell, the cells closer than the safety distance in the plane (itself included)
        self._near = (self._rule.near_ptr, self._rule.near_idx)
        self._waited: dict[str, int] = {}

    def _too_close(self, cell: int, occupied: np.ndarray) -> bool:
        ptr, idx = self._near
        return bool(occupied[idx[ptr[cell] : ptr[cell + 1]]].any())

    def plan(self, snapshot: FleetSnapshot) -> Plan:
        t0 = time.perf_counter()
        agvs = snapshot.agvs
        traj = self._roll_forward(agvs)
        adv = (traj[:, 1:] != traj[:, :-1]).sum(axis=1)
        dt = time.perf_counter() - t0
        # validated, with the fallbacks, by the cycle (cycle.py), as every controller's plan
        return Plan(snapshot.cycle, tuple(a.agv_id for a in agvs), traj, adv,
                    float(adv.sum()), self.name, "", None,
                    {"build": 0.0, "solve": dt, "total": dt})

    def _roll_forward(self, agvs) -> np.ndarray:
        """``(n, K+1)`` cells of the AGVs under the rules over the horizon; remembers how
        long each has waited at the end of the executed steps."""
        K = self.config.horizon_steps
        n = len(agvs)
        paths = [a.path_ahead for a in agvs]
        pos_idx = np.zeros(n, dtype=np.int64)
        traj = np.empty((n, K + 1), dtype=np.int64)
        traj[:, 0] = [a.cell for a in agvs]
        waited = np.array([self._waited.get(a.agv_id, 0) for a in agvs])
        prio = np.array([a.agv_id in self.priority_agvs for a in agvs])
        executed_wait = waited.copy()
        for t in range(K):
            traj[:, t + 1] = self._step(agvs, paths, traj[:, t], pos_idx, waited, prio)
            if t + 1 == self.config.execute_steps:
                executed_wait = waited.copy()
        for a, w in zip(agvs, executed_wait):
            self._waited[a.agv_id] = int(w)
        return traj

    def _step(self, agvs, paths, cur, pos_idx, waited, prio) -> np.ndarray:
        """The cells after one time step from ``cur``: AGVs already in an intersection first,
        then priority routes, then the longest waiting. Updates ``pos_idx`` (index into each
        path) and ``waited`` (steps waited) in place."""
        n = len(agvs)
        waited_before = waited.copy()
        holder = {}
        for i in range(n):
            z = self.zone_of[cur[i]]
            if z >= 0:
                holder.setdefault(int(z), i)
        occupied = np.zeros(self.cells.num_cells, dtype=bool)
        occupied[cur] = True
        nxt = cur.copy()
        inside = np.array([self.zone_of[c] >= 0 for c in cur])
        order = sorted(range(n), key=lambda i: (not inside[i], not prio[i], -waited[i], i))
        for i in order:
            moved = False
            k = pos_idx[i] + 1
            if agvs[i].active and k < len(paths[i]):
                c_next = paths[i][k]
                occupied[cur[i]] = False  # my own cell does not block me
                z = int(self.zone_of[c_next])
                if self._may_advance(paths[i], k, cur[i], z, holder.get(z, i) == i, occupied):
                    nxt[i] = c_next
                    pos_idx[i] = k
                    moved = True
                    if z >= 0:
                        holder[z] = i
                occupied[nxt[i]] = True
                if moved:
                    occupied[cur[i]] = True  # still there until the step ends
            if agvs[i].active:
                waited[i] = 0 if moved else waited[i] + 1
        while True:  # moves that pass too close between the steps: the later one holds
            i = self._last_passing(cur, nxt, order)
            if i < 0:
                return nxt
            nxt[i] = cur[i]
            pos_idx[i] -= 1
            waited[i] = waited_before[i] + 1

    def _last_passing(self, cur, nxt, order) -> int:
        """The AGV latest in ``order`` whose move ``cur -> nxt`` shares a move clique with
        another AGV's (their centres would pass closer than the safety distance between the
        steps), or −1."""
        rule = self._rule
        if not rule.move_cliques:
            return -1
        m = rule.move_index(cur, nxt, self.cells.num_cells)
        ptr, idx = rule.move_ptr, rule.move_clique
        holders: dict[int, list[int]] = {}
        for i in np.flatnonzero(m >= 0):
            for q in idx[ptr[m[i]] : ptr[m[i] + 1]]:
                holders.setdefault(int(q), []).append(int(i))
        rank = {i: r for r, i in enumerate(order)}
        late = [max(movers, key=rank.__getitem__) for ids in holders.values() if len(ids) > 1
                for movers in [[i for i in ids if nxt[i] != cur[i]]] if movers]
        return max(late, key=rank.__getitem__) if late else -1

    def _may_advance(self, path, k, here, z, zone_mine: bool, occupied) -> bool:
        """Whether an AGV at cell ``here`` may move to ``path[k]`` (in zone ``z``, −1: none):
        it keeps the safety distance, no other AGV holds the zone (``zone_mine``), and on
        entering the zone the lane after it has room."""
        ok = not self._too_close(path[k], occupied)
        if ok and z >= 0 and not zone_mine:
            ok = False  # another AGV holds this intersection
        if ok and z >= 0 and self.zone_of[here] != z:
            ok = self._exit_clear(path, k, z, occupied)
        return ok

    def _exit_clear(self, path, k, z, occupied) -> bool:
        """Room for the AGV on its lane after zone ``z``: the first cell past the zone and the
        safety distance beyond it are free (it will not stop inside the intersection)."""
        j = k
        while j < len(path) and self.zone_of[path[j]] == z:
            j += 1
        if j >= len(path):
            return True
        for c in path[j : j + self.sep]:
            if occupied[c] or self._too_close(c, occupied):
                return False
        return True
