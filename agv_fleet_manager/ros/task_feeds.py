"""Tasks for the fleet (the ``task_dispatcher`` node's logic).

Default: the paper's fixed loops, one Task per AGV of the plant file's fleet section (its
route, ``loop=True``). Options: random station-to-station tasks, an AGV gets its next one when
it arrives at its destination station; one-shot goals (:class:`OneShotTasks`), one task per
AGV to one station, confirmed against what the planner says it planned with.
"""

from __future__ import annotations

import random
from collections.abc import Mapping, Sequence

from ..control.messages import TaskSpec
from ..core.plant import Plant


def loop_tasks(plant: Plant, agv_ids: Sequence[str] | None = None) -> list[TaskSpec]:
    """One loop task per fleet entry of ``plant`` (restricted to ``agv_ids`` if given).

    Raises:
        ValueError: an AGV in ``agv_ids`` is not in the plant's fleet section.
    """
    fleet = {f.agv_id: f for f in plant.fleet}
    ids = list(agv_ids) if agv_ids else list(fleet)
    missing = [a for a in ids if a not in fleet]
    if missing:
        raise ValueError(f"AGV(s) {missing} have no route in plant {plant.name!r}'s fleet "
                         f"section ({sorted(fleet)}); add them there or use mode 'random'")
    return [TaskSpec(f"loop-{a}-{fleet[a].route}", a, (), True, fleet[a].route) for a in ids]


class RandomStationTasks:
    """Random station-to-station tasks, reproducible from ``seed``.

    Each task is one station other than the one the AGV is at (``loop=False``).
    """

    def __init__(self, plant: Plant, agv_ids: Sequence[str], seed: int = 0):
        if len(plant.stations) < 2:
            raise ValueError(f"plant {plant.name!r} has {len(plant.stations)} station(s); "
                             "random tasks need at least two")
        self.plant = plant
        self.rng = random.Random(seed)
        self.stations = sorted(plant.stations)
        self.current: dict[str, TaskSpec] = {}
        self.counter = 0
        self.agv_ids = tuple(agv_ids)

    def next_task(self, agv_id: str, at_station: str | None = None) -> TaskSpec:
        choices = [s for s in self.stations if s != at_station]
        dest = self.rng.choice(choices)
        self.counter += 1
        task = TaskSpec(f"task-{self.counter:05d}-{agv_id}-{dest}", agv_id, (dest,), False, "")
        self.current[agv_id] = task
        return task

    def destination_node(self, agv_id: str) -> str | None:
        t = self.current.get(agv_id)
        return self.plant.stations[t.stations[-1]] if t else None


def goal_station(plant: Plant, goal: str) -> str:
    """The station a goal names: a station of ``plant``, or the station at node ``goal``.

    Raises:
        ValueError: neither (the message says how to add one).
    """
    if goal in plant.stations:
        return goal
    at = sorted(s for s, n in plant.stations.items() if n == goal)
    if at:
        return at[0]
    if goal in plant.graph:
        raise ValueError(f"goal {goal!r} is a node of plant {plant.name!r} without a station; "
                         "tasks name stations: add a station at it to the plant file")
    raise ValueError(f"goal {goal!r} is neither a station nor a node of plant {plant.name!r}"
                     f" (stations: {sorted(plant.stations)[:10]}...)")


def goal_node(plant: Plant, goal: str) -> str:
    """The plant node a goal names: a node, or the node of station ``goal``.

    Raises:
        ValueError: neither.
    """
    if goal in plant.graph:
        return goal
    if goal in plant.stations:
        return plant.stations[goal]
    raise ValueError(f"goal {goal!r} is neither a node nor a station of plant "
                     f"{plant.name!r}; check the 'goals' entry")


class OneShotTasks:
    """One task per AGV, to one station (``loop=False``), and which of them the planner
    still lacks.

    Args:
        plant: the site (goals are resolved to its stations).
        goals: AGV id -> station, or node with a station.

    Raises:
        ValueError: a goal without a station (see :func:`goal_station`).
    """

    def __init__(self, plant: Plant, goals: Mapping[str, str] | Sequence[tuple[str, str]]):
        items = goals.items() if isinstance(goals, Mapping) else goals
        self.tasks: dict[str, TaskSpec] = {}
        for agv, goal in items:
            st = goal_station(plant, goal)
            self.tasks[agv] = TaskSpec(f"goal-{agv}-{st}", agv, (st,), False, "")

    def all(self) -> list[TaskSpec]:
        return list(self.tasks.values())

    def missing(self, input_agvs: Sequence[str], input_task_ids: Sequence[str]
                ) -> list[TaskSpec]:
        """The tasks of the AGVs that a planner status lists with another task (or none):
        to send again. AGVs the status does not list are not judged."""
        out = []
        for a, tid in zip(input_agvs, input_task_ids):
            t = self.tasks.get(a)
            if t is not None and tid != t.task_id:
                out.append(t)
        return out
