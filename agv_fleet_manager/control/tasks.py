"""Where the goals of AGVs on task routes come from, when the host hands them out as they
arrive (the simulator; a plant's dispatcher sends :class:`~.messages.TaskSpec` instead).

:class:`TaskSource` is the interface: ``next_goal(agv_id, at_node)`` returns a plant node, or
None when the AGV has no more tasks (it parks where it is)."""

from __future__ import annotations

import numpy as np


class TaskSource:
    """Goals for AGVs on task routes (see the module docstring)."""

    def next_goal(self, agv_id: str, at_node: str) -> str | None:  # pragma: no cover
        raise NotImplementedError


class RandomGoals(TaskSource):
    """Lifelong: a new goal, drawn from ``goals``, every time an AGV arrives."""

    def __init__(self, goals: list[str], seed: int = 0):
        if not goals:
            raise ValueError("RandomGoals needs at least one goal node")
        self.goals = list(goals)
        self.rng = np.random.default_rng(seed)

    def next_goal(self, agv_id, at_node):
        while True:
            g = self.goals[int(self.rng.integers(len(self.goals)))]
            if g != at_node or len(self.goals) == 1:
                return g


class OneShot(TaskSource):
    """Each AGV gets one goal; after reaching it, it is done (and parks there)."""

    def __init__(self, goals: dict[str, str]):
        self.goals = dict(goals)
        self.given: set[str] = set()

    def next_goal(self, agv_id, at_node):
        if agv_id in self.given:
            return None
        self.given.add(agv_id)
        return self.goals[agv_id]
