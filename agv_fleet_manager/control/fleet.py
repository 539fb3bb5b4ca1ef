"""The fleet manager: the one planning object that the simulator, the ROS ``planner`` node and
bag replay all drive (DESIGN.md §5; as openTCS runs simulated and real vehicles through one
kernel, and as pypibt's ``step()`` is its whole brain).

It owns, for one fleet: each AGV's route progress (:class:`~.vehicle.Vehicle`; from state
reports through :class:`~.tracking.FleetTracker`, or from exact cells in the simulator), its
task route, the coordination rules (:class:`~.coordination.Coordinator`: detours, waiting
priorities, standoffs, refuges, maneuvers), the controller that solves each cycle, and the
arrival bookkeeping. Hosts give it inputs and take its decisions; it never reaches into them.

Two ways in, one brain:

* **Exact** (the simulator, lockstep): :meth:`FleetManager.place_on_route` /
  :meth:`FleetManager.start_tasks`, then per time step :meth:`FleetManager.observe_step`
  with every AGV's cell, and per cycle :meth:`FleetManager.snapshot` and
  :meth:`FleetManager.decide`.
* **Reports** (the node, bag replay): :meth:`FleetManager.report_state` and
  :meth:`FleetManager.set_task` as messages arrive, per cycle
  :meth:`FleetManager.cycle_snapshot`, the controller (on a worker with a deadline:
  :class:`~.cycle.PlanningCycle`), and :meth:`FleetManager.adopt` of the plan handed out.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from ..core.blocks import find_blocks
from ..core.cells import CellGraph
from ..core.clearance import plane_conflicts
from ..core.routes import RouteDatabase
from ..core.types import AgvSnapshot, FleetSnapshot, Plan, PlanningConfig
from .block_view import block_view
from .blocks import BlockAllocation, BlockTable
from .coordination import Coordinator
from .cycle import CycleOutcome, PlanningCycle
from .detours import DetourPolicy
from .hazard import hold_command, stop_holds
from .maneuver_rule import ManeuverRule
from .messages import CommandSpec, InputProblem, StateReport, TaskSpec
from .regions import keep_clear
from .tasks import TaskSource
from .tour_yield import TourYield, TourYields
from .tracking import FleetTracker, SnapshotResult
from .vehicle import Vehicle


@dataclass
class CycleDecision:
    """What :meth:`FleetManager.plan_cycle` decided: the snapshot it planned from (with who
    was stale or missing, and why) and the cycle's outcome (None: no AGV to plan for)."""

    snapshot: SnapshotResult
    outcome: CycleOutcome | None


class FleetManager:
    """Route progress, coordination and planning for one fleet (see the module docstring).

    Args:
        cells: the discretised plant.
        config: planning parameters.
        controller: anything with ``plan(FleetSnapshot) -> Plan`` and a ``name`` (a
            :class:`~.optimising.OptimisingController` or the conventional controller).
        agv_ids: the fleet, in snapshot order.
        routes: route database (shared between hosts that have one).
        detours: the coordination rules' policy; None turns them off (the paper's model:
            one path per AGV).
        tasks: where the next goal of an AGV that arrives comes from; None: it parks until
            it is given a task (:meth:`set_task`, :meth:`assign_goal`).
        off_plant_tolerance_m: a pose farther than this from every cell is off the plant.
        blocks: apply the block rule to the plant's two-way single-lane aisles and dead-end
            spurs (:mod:`.blocks`: an AGV enters one only when it can leave it).
        block_stop_cells: where an AGV waits for a block: this many cells before its entry
            (default: the separation; a controller that reserves the cells round a branch
            node, the conventional one, needs its zone radius in cells + 1).
    """

    def __init__(self, cells: CellGraph, config: PlanningConfig, controller,
                 agv_ids: Sequence[str], *, routes: RouteDatabase | None = None,
                 detours: DetourPolicy | None = None, tasks: TaskSource | None = None,
                 off_plant_tolerance_m: float = 0.5, blocks: bool = True,
                 block_stop_cells: int | None = None):
        self.cells, self.config = cells, config
        self.routes = routes or RouteDatabase(cells)
        self.tracker = FleetTracker(cells, self.routes, agv_ids, config, off_plant_tolerance_m)
        self.vehicles: list[Vehicle] = list(self.tracker.tracks.values())
        self.by_id = {v.agv_id: i for i, v in enumerate(self.vehicles)}
        self.tasks = tasks
        self.tasks_done = 0
        self._first_cycle_s: float | None = None  # reports: the first complete snapshot
        self.arrivals: dict[str, float] = {}  # first time each AGV parked for good
        self.last_arrival: dict[str, float] = {}  # latest time each came to rest at its goal
        self.lookahead = self.tracker.lookahead
        self._cell_node = {c: n for n, c in cells.node_cell.items()}
        self.coordinator = (Coordinator(cells, config, detours, self.vehicles, self._arrive)
                            if detours is not None else None)
        self.cycle = PlanningCycle(controller, cells, config)
        # A block the horizon sees across is left to the route problem and the coordination
        # rules: on grids (MovingAI maps) nearly every lane between junctions is a short
        # two-way aisle, and the block rule there only costs throughput.
        found = [b for b in (find_blocks(cells, config.min_separation_cells) if blocks else ())
                 if len(b.cells) > config.horizon_steps or b.kind == "spur"]
        found = [dataclasses.replace(b, block_id=i) for i, b in enumerate(found)]
        if block_stop_cells is None:  # what the controller needs, if it says
            block_stop_cells = getattr(controller, "block_stop_cells", None)
        self.block_table = (BlockTable(found, cells, config, stop_cells=block_stop_cells)
                            if found else None)
        self.last_allocation: BlockAllocation | None = None
        # station tours that hold a run they never leave, or wait where its holder must come
        # out, leave it and come back (.tour_yield); the last cycle's yields
        self.tour_yields = (TourYields(cells, self.routes, self.block_table, config)
                            if self.block_table is not None else None)
        self.last_yields: tuple[TourYield, ...] = ()
        # out-of-cycle holds (.hazard): how many stops were met, the holds for the host to
        # send at once, and what happened, for the next cycle's status
        self.hazards = 0
        self._holds: list[CommandSpec] = []
        self._hazard_notes: list[str] = []

    @property
    def controller(self):
        """The controller that plans each cycle."""
        return self.cycle.controller

    @property
    def name(self) -> str:
        return getattr(self.controller, "name", type(self.controller).__name__)

    @property
    def maneuver_stats(self) -> dict:
        if self.coordinator is None:
            return ManeuverRule().maneuver_stats  # none started
        return self.coordinator.maneuver_stats

    # -- exact inputs (the simulator) ----------------------------------------------------

    def place_on_route(self, agv_id: str, route: str, start_node: str) -> None:
        """AGV ``agv_id`` drives the plant's route ``route`` (a loop repeats), from
        ``start_node``."""
        v = self.vehicles[self.by_id[agv_id]]
        path = self.routes.loop(route)
        r = self.cells.plant.routes[route]
        v.follow(path, 0 if r.loop else None, path.index(self.cells.node_cell[start_node]))
        v.priority_route = bool(r.priority)

    def start_tasks(self, starts: dict[str, str], time_s: float = 0.0) -> None:
        """Each AGV of ``starts`` stands at its node and takes its first goal from
        ``tasks``."""
        for agv_id, node in starts.items():
            v = self.vehicles[self.by_id[agv_id]]
            v.follow((self.cells.node_cell[node],))
            self._next_task(v, time_s)

    def observe_step(self, cells_now: np.ndarray, time_s: float) -> np.ndarray:
        """Every AGV's cell after one time step (exact; ``time_s`` is the step's end).

        Returns which AGVs had a task during the step (before arrivals are processed).

        Raises:
            RuntimeError: an AGV moved to a cell that is not the next one of its route.
        """
        busy = np.array([v.has_task for v in self.vehicles], dtype=bool)
        for i, v in enumerate(self.vehicles):
            c = int(cells_now[i])
            if c != v.cell:
                ahead = v.path_ahead(2)
                if len(ahead) < 2 or c != ahead[1]:
                    raise RuntimeError(f"controller {self.name} moved {v.agv_id} off its "
                                       f"route: {v.cell} -> {c}")
                v.advance()
                v.still_steps = 0
            elif v.has_task:
                v.still_steps += 1
        for v in self.vehicles:
            self._check_arrival(v, time_s)
        return busy

    # -- reports (the node, bag replay) --------------------------------------------------

    def set_task(self, task: TaskSpec) -> InputProblem | None:
        """Adopt ``task`` (a route, or stations to visit) for its AGV."""
        with self.tracker.lock:
            i = self.by_id.get(task.agv_id)
            v = self.vehicles[i] if i is not None else None
            old = v.task if v is not None else None
            p = self.tracker.set_task(task)
            if p is None and v is not None and v.path is not None and v.task is not old:
                v.done = v.aside = False
                if self.coordinator is not None:  # it may be there already
                    self._check_arrival(v, v.stamp_s)
            return p

    def report_state(self, r: StateReport, topic_agv: str | None = None,
                     now_s: float | None = None) -> InputProblem | None:
        """Take an AGV's state report (``now_s``: the host's clock on arrival, to refuse
        stamps in the future or far in the past); returns the problem when it is
        unusable."""
        with self.tracker.lock:
            i = self.by_id.get(topic_agv or r.agv_id)
            v = self.vehicles[i] if i is not None else None
            before = (v.cell, v.stamp_s) if v is not None else None
            was_error = v is not None and v.bad is not None and v.bad.kind == "agv_error"
            p = self.tracker.update_state(r, topic_agv, now_s)
            if (p is not None and p.kind == "agv_error" and v is not None and v.bad is p
                    and not was_error and v.cell is not None):
                self._stopped(v, now_s if now_s is not None and math.isfinite(now_s)
                              else r.stamp_s)
            r = self.tracker.as_of_arrival(r, now_s)  # the stamp the tracker took
            if p is None and v is not None and v.stamp_s == r.stamp_s and before[0] is not None:
                # standing still before the first cycle is not waiting: no one was told to go
                since = before[1] if self._first_cycle_s is None else max(before[1],
                                                                          self._first_cycle_s)
                steps = int(round((r.stamp_s - since) / self.config.dt_s)) \
                    if self._first_cycle_s is not None else 0
                if v.cell != before[0]:
                    v.still_steps = 0
                elif v.has_task and steps > 0:
                    v.still_steps += steps
                # Arrivals are judged on new observations, as the simulator judges them after
                # each step: a report again for the same instant and cell (a mock AGV's after
                # a command) must not end a move-aside just adopted, whose route starts and
                # ends at the goal it stands on.
                if self.coordinator is not None and (r.stamp_s > before[1] + 1e-9
                                                     or v.cell != before[0]):
                    self._check_arrival(v, r.stamp_s)
            return p

    def _stopped(self, v: Vehicle, now_s: float) -> None:
        """``v`` has just reported STATUS_ERROR: hold at once the AGVs whose commands would
        take them near it (:mod:`.hazard`), and remember the holds as their commands."""
        body = {int(v.cell), *map(int, self.cells.neighbours(v.cell))}
        cmds = {t.agv_id: t.command for t in self.vehicles
                if t.command is not None and t is not v}
        pc = plane_conflicts(self.cells, self.config.safety_distance_m)
        seen = {t.agv_id: t.pose_xy[:2] for t in self.vehicles if t.pose_xy is not None}
        holds = stop_holds({v.agv_id: body}, cmds, now_s, (pc.near_ptr, pc.near_idx), seen)
        out = [hold_command(cmds[h.agv_id], h.cell, h.xy, now_s) for h in holds]
        self.hazards += 1
        if out:
            self.tracker.note_commands(out)
            self._holds.extend(out)
        self._hazard_notes.append(
            f"{v.agv_id} stopped (STATUS_ERROR) at cell {v.cell} at {now_s:.2f} s: "
            + (f"{len(out)} AGV(s) whose commands came near it held at once: "
               + ", ".join(f"{h.agv_id} at cell {h.cell}" for h in holds[:8])
               + (" ..." if len(holds) > 8 else "") if holds
               else "no AGV's command came near it"))

    def take_holds(self) -> list[CommandSpec]:
        """The out-of-cycle holds to send now (then forgotten here). A host that takes state
        reports sends them as soon as :meth:`report_state` returns: the tracker already
        counts them as what those AGVs were told."""
        with self.tracker.lock:
            out, self._holds = self._holds, []
            return out

    def take_hazard_notes(self) -> list[str]:
        """What the out-of-cycle holds did since the last call (for the cycle's status)."""
        with self.tracker.lock:
            out, self._hazard_notes = self._hazard_notes, []
            return out

    # -- the cycle ------------------------------------------------------------------------

    def snapshot(self, cycle: int, time_s: float) -> FleetSnapshot:
        """The fleet at ``time_s`` from exact positions (the simulator)."""
        if self.coordinator is not None:
            return self._blocks(self.coordinator.snapshot(cycle, time_s))
        return self._blocks(FleetSnapshot(
            tuple(AgvSnapshot(v.agv_id, v.path_ahead(self.lookahead), active=not v.done)
                  for v in self.vehicles),
            time_s=time_s, cycle=cycle))

    def cycle_snapshot(self, now_s: float, cycle: int, stale_after_s: float
                       ) -> SnapshotResult:
        """The fleet at ``now_s`` from state reports: AGVs with fresh good data and a route
        are planned (with the coordination rules, when on); stale or bad ones are fixed
        obstacles; never-seen ones are left out (then the rules wait until all are seen)."""
        base = self.tracker.snapshot(now_s, cycle, stale_after_s)
        if base.missing:
            return self._ghosts(base)
        if self._first_cycle_s is None:
            self._first_cycle_s = now_s
        if self.coordinator is None:
            return self._kept_clear(self._ghosts(replace(base, snapshot=self._blocks(
                base.snapshot))))
        with self.tracker.lock:
            stale = set(base.stale)
            fixed = frozenset(i for i, v in enumerate(self.vehicles)
                              if v.agv_id in stale or v.path is None)
            snap = self.coordinator.snapshot(cycle, now_s, fixed)
            # loop routes are never re-routed: their entries stay the tracker's (which
            # predicts a lagging AGV along its last command); so do those of AGVs whose
            # state is older than the instant and whose command has taken them on since:
            # the rules start each entry at the cell last reported, where it no longer is
            keep = fixed | {i for i, v in enumerate(self.vehicles)
                            if v.loop or base.snapshot.agvs[i].cell != v.cell}
        entries = tuple(base.snapshot.agvs[i] if i in keep else a
                        for i, a in enumerate(snap.agvs))
        return self._kept_clear(self._ghosts(replace(base, snapshot=self._blocks(
            FleetSnapshot(entries, time_s=now_s, cycle=cycle)))))

    def _kept_clear(self, res: SnapshotResult) -> SnapshotResult:
        """Every path cut before it comes within the safety distance of another AGV's
        region (:mod:`.regions`: an old state's uncertainty, a non-compliant AGV)."""
        if not res.regions:
            return res
        snap, cut = keep_clear(res.snapshot, res.regions, self.cells,
                               self.config.safety_distance_m)
        notes = tuple(f"{a}: kept clear of, {len(c)} cell(s) round it" for a, c in
                      sorted(res.regions.items()) if len(c) > 2)
        if cut:
            notes += (f"{len(cut)} AGV(s) stop short of another's region: "
                      f"{', '.join(cut[:5])}" + (" ..." if len(cut) > 5 else ""),)
        return replace(res, snapshot=snap, notes=res.notes + notes)

    GHOST = "\u2020"  # ids of obstacle entries for the other places of a duplicate id

    def is_ghost(self, agv_id: str) -> bool:
        """An obstacle entry of :meth:`cycle_snapshot` that is no AGV (gets no command)."""
        return agv_id not in self.by_id and self.GHOST in agv_id

    def _ghosts(self, res: SnapshotResult) -> SnapshotResult:
        """The snapshot with a fixed obstacle at each other place an AGV with a duplicate id
        reports from (:meth:`FleetTracker._duplicate`): the unknown vehicle there is kept
        clear of like any obstacle."""
        extra = []
        with self.tracker.lock:
            for v in self.vehicles:
                if v.ghost_cells and v.bad is not None and v.bad.kind == "duplicate_id":
                    extra += [AgvSnapshot(f"{v.agv_id}{self.GHOST}{k}", (int(c),), active=False)
                              for k, c in enumerate(sorted(v.ghost_cells))]
        if not extra:
            return res
        snap = res.snapshot
        return replace(res, snapshot=FleetSnapshot(snap.agvs + tuple(extra),
                                                   time_s=snap.time_s, cycle=snap.cycle),
                       notes=res.notes + tuple(f"{e.agv_id}: obstacle at cell "
                                               f"{e.path_ahead[0]} (duplicate id)"
                                               for e in extra))

    def _blocks(self, snap: FleetSnapshot) -> FleetSnapshot:
        """The block rule: each path cut where the AGV would enter an aisle or spur it has
        not been granted. The table sees each AGV's route further ahead than the snapshot
        (to the block's exit); an entry that does not start the AGV's route (a lagging AGV
        predicted along its command) is judged on what the snapshot shows."""
        table = self.block_table
        if table is None:
            return snap
        with self.tracker.lock:
            # The rule binds AGVs on fixed routes; those on task routes are the coordination
            # rules' (detours, standoffs and maneuvers re-route them round a head-on meeting;
            # binding them too cost throughput on grid warehouses: README "How it works").
            ruled = {v.agv_id for v in self.vehicles if v.loop}
            if not ruled:
                return snap
            seen = self._block_view(snap, table.lookahead_cells, table)
        prio = [a.agv_id for a in sorted(snap.agvs, key=lambda a: -a.priority)]
        self.last_allocation = alloc = table.update(seen, prio)
        cut = table.restrict(snap, alloc)
        with self.tracker.lock:  # the new routes agree with this cycle's cut paths
            vehicles = {v.agv_id: v for v in self.vehicles}
            self.last_yields = tuple(self.tour_yields.decide(vehicles, snap.agvs, seen, alloc,
                                                             ruled))
            self.tour_yields.apply(vehicles, self.last_yields, alloc.cycle)
        return FleetSnapshot(tuple(c if c.agv_id in ruled else a
                                   for a, c in zip(snap.agvs, cut.agvs)),
                             time_s=snap.time_s, cycle=snap.cycle)

    def _block_view(self, snap: FleetSnapshot, n: int, table: BlockTable | None = None
                    ) -> list[AgvSnapshot]:
        """Each AGV as the block table sees it (:func:`.block_view.block_view`)."""
        return block_view(snap, {v.agv_id: v for v in self.vehicles}, n, table)

    def plan_cycle(self, now_s: float, cycle: int, *, stale_after_s: float,
                   deadline_s: float, require_all: bool = True) -> CycleDecision:
        """One cycle from state reports: the snapshot, then the controller on the cycle's
        worker with ``deadline_s`` (wall s), its plan checked by the validator, or a
        fallback (:class:`~.cycle.PlanningCycle`). With ``require_all``, nobody moves while
        an AGV has never reported (it could be anywhere). No plan when no AGV has reported a
        usable state. Hand the plan out with :meth:`hand_out` (or :meth:`discard` it)."""
        snap = self.cycle_snapshot(now_s, cycle, stale_after_s)
        if not snap.snapshot.agvs:
            return CycleDecision(snap, None)
        if snap.missing and require_all:
            out = self.cycle.hold(
                snap.snapshot, f"no state yet from {', '.join(snap.missing)}, whose position "
                "is unknown (start it, fix its id, or remove it from 'agv_ids'; or set "
                "require_all_agvs false)")
        else:
            out = self.cycle.run(snap.snapshot, deadline_s)
        return CycleDecision(snap, out)

    def hand_out(self, plan: Plan, commands: Sequence[CommandSpec]) -> None:
        """``plan`` was handed out as ``commands`` (what the AGVs were actually told)."""
        self.adopt(plan)
        self.tracker.note_commands(commands)

    def discard(self) -> None:
        """The cycle's plan was not handed out (ready too late): the AGVs follow the one
        before, and fallbacks continue from that."""
        self.cycle.discard()

    def set_controller(self, controller) -> None:
        """Use ``controller`` from the next cycle on."""
        self.cycle.set_controller(controller)

    def set_policy(self, detours: DetourPolicy | None) -> None:
        """New coordination settings from the next cycle on (None: off). Turning them on
        starts with fresh coordination state; a change keeps it."""
        with self.tracker.lock:
            if detours is None:
                self.coordinator = None
            elif self.coordinator is None:
                self.coordinator = Coordinator(self.cells, self.config, detours,
                                               self.vehicles, self._arrive)
            else:
                self.coordinator.policy = detours

    def shutdown(self) -> None:
        self.cycle.shutdown()

    def decide(self, snapshot: FleetSnapshot) -> CycleOutcome:
        """One cycle for lockstep hosts (the simulator): the controller's plan for
        ``snapshot``, validated once, with the same fallbacks as from reports, adopted."""
        out = self.cycle.run_inline(snapshot)
        self.adopt(out.plan)
        return out

    def adopt(self, plan: Plan) -> None:
        """The plan handed out: an AGV whose planned cells follow an offered detour takes it
        as its route (coordination only)."""
        if self.coordinator is None:
            return
        ids = tuple(v.agv_id for v in self.vehicles)
        if tuple(plan.agv_ids[:len(ids)]) != ids:
            return  # not a plan for the whole fleet (e.g. one built while some were missing)
        with self.tracker.lock:  # (rows past the fleet's: obstacles of a duplicate id)
            self.coordinator.adopt(np.asarray(plan.trajectories)[:len(ids)])

    # -- arrivals -------------------------------------------------------------------------

    def _check_arrival(self, v: Vehicle, time_s: float) -> None:
        if v.maneuver is not None:
            at_end = v.index == len(v.path) - 1 and v.cell == v.maneuver_home
            if at_end and v.maneuver_arrived is None:
                v.maneuver_arrived = time_s  # there, and stays
            return
        if v.loop or v.done or v.path is None:
            return
        # with detours, a detour may pass through its goal: there is there
        if v.index == len(v.path) - 1 or (self.coordinator is not None
                                          and v.path[v.index] == v.path[-1]):
            if v.yield_to is not None:  # in its refuge: waits (standoff rule)
                return
            self._arrive(v, time_s)

    def _arrive(self, v: Vehicle, time_s: float) -> None:
        """A task-route AGV reached the end of its route: its goal."""
        v.age_steps = 0
        if v.aside:  # back at its goal after letting another pass
            v.aside = False
            v.pushed_by.clear()
            v.park()
            self.last_arrival[v.agv_id] = time_s
            return
        v.stale_steps = v.parked_steps = 0  # a fresh start for the next task (or parking)
        self.tasks_done += 1
        self._next_task(v, time_s)

    def _next_task(self, v: Vehicle, time_s: float) -> None:
        """Give an AGV standing at the end of its route its next route (or park it)."""
        node = self._cell_node.get(v.cell)
        goal = (self.tasks.next_goal(v.agv_id, node)
                if self.tasks is not None and node is not None else None)
        if goal is None:
            v.park()
            self.arrivals.setdefault(v.agv_id, time_s)
            self.last_arrival[v.agv_id] = time_s
            return
        self.assign_goal(v.agv_id, goal, time_s)

    def assign_goal(self, agv_id: str, goal: str, time_s: float = math.nan) -> None:
        """Send AGV ``agv_id`` (standing on a plant node) to plant node ``goal``."""
        v = self.vehicles[self.by_id[agv_id]]
        path = self.routes.shortest(self._cell_node[v.cell], goal)
        v.done = False
        v.follow(path)
        if len(path) == 1:  # already there
            self.tasks_done += 1
            self._next_task(v, time_s)
