"""Tasks for the fleet (the ``task_dispatcher`` node's logic).

Default: the paper's fixed loops, one Task per AGV of the plant file's fleet section (its
route, ``loop=True``). Option: random station-to-station tasks; an AGV gets its next one when
it arrives at its destination station.
"""

from __future__ import annotations

import random
from collections.abc import Sequence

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
