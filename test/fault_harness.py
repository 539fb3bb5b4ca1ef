"""The fault tests' harness (``test/test_faults.py``): the ``agv_emulator`` process's JSON
lines collected as they come, bounded waits on conditions, each fault observed in a window
(:class:`Observation`), and putting AGVs back on their routes after a fault that drove or
jumped them off (a collision would otherwise last for good)."""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass, field

import pytest

from .conftest import PAPER
from .event_lines import EventLines

IDS = [f"agv{i:02d}" for i in range(1, 11)]
PERIOD_S = 2.0
PLANNER = {"solver": "sa", "period_s": PERIOD_S, "deadline_s": 1.5, "time_limit_s": 1.0}
CYCLES = 3  # planning cycles per fault


@dataclass
class Observation:
    """What one fault's window recorded: the emulator's report, the planner's statuses and
    diagnostics of the window."""

    report: dict
    statuses: list[dict]
    diags: list[dict]
    done: list = field(default_factory=list)  # what the emulator said it did
    after: Observation | None = None  # the cycles after the fault was cleared, if observed

    def published(self) -> list[dict]:
        """The statuses of cycles whose plan was published (not dropped as late)."""
        return [s for s in self.statuses if s["backend"] and not dropped_late(s)]

    def text(self) -> str:
        """Every status message and diagnostics value of the window, for searching."""
        parts = [s["message"] for s in self.statuses]
        for d in self.diags:
            parts += [d["message"], *map(str, d["values"].values())]
        return "\n".join(parts)

    def commanded(self) -> dict[int, int]:
        """Cycle -> how many AGVs received its command."""
        return {c: n for c, n, _ in self.report["cycles"]}

    def summary(self) -> dict:
        r = self.report
        return {"cycles": [(s["cycle"], "late" if dropped_late(s) else s["backend"],
                            len(s["stale"])) for s in self.statuses],
                "commanded": r["cycles"], "safety": {k: r["safety"][k] for k in (
                    "min_centre_m", "near_misses", "contacts")} | {
                    "violations": r["safety"]["violations"][:3]},
                "refused": r["commands"]["refused"], "ignored": r["commands"]["ignored"],
                "backward": r["backward"], "behind_reported": r["behind_reported"],
                "teleport": r["teleport"],
                "latency_ms": r["latency_ms"]["used_state_to_command"]}


def dropped_late(status: dict) -> bool:
    """The planner's status of a cycle whose plan came too late and was not published."""
    return "late_tolerance_s" in status["fallback"]


class Emulator(EventLines):
    """The emulator process: its JSON lines collected as they come, bounded waits."""

    who = "the emulator"

    def __init__(self, proc, fleet):
        super().__init__(proc, fleet)
        self.statuses: list[dict] = []
        self.diags: list[dict] = []
        self.answers: dict[int, dict] = {}
        self._id = 0

    def _take(self, ev: dict) -> None:
        kind = ev.get("event")
        if kind == "status":
            self.statuses.append(ev)
        elif kind == "diagnostics":
            self.diags.append(ev)
        elif ev.get("id") is not None:
            self.answers[ev["id"]] = ev
        elif kind == "error":
            pytest.fail(f"the emulator could not do {ev.get('line')}: {ev['error']}")

    def ask(self, cmd: str, timeout_s: float = 20.0, **kw) -> dict:
        """Send a stdin command and wait for its answer (an error fails the test)."""
        self._id += 1
        n = self._id
        self.proc.popen.stdin.write(json.dumps({"cmd": cmd, "id": n, **kw}) + "\n")
        self.proc.popen.stdin.flush()
        self.wait(lambda: n in self.answers, timeout_s, f"the emulator's answer to {cmd}")
        ans = self.answers.pop(n)
        if ans.get("event") == "error":
            pytest.fail(f"the emulator refused {cmd} {kw}: {ans['error']}")
        return ans

    def last_cycle(self) -> int:
        return max((s["cycle"] for s in self.statuses), default=0)

    def wait_cycles(self, n: int, timeout_s: float | None = None) -> None:
        c = self.last_cycle()
        self.wait(lambda: self.last_cycle() >= c + n, timeout_s or 10 + 3 * n * PERIOD_S,
                  f"{n} more planning cycles after cycle {c}")

    def settle(self, timeout_s: float = 30.0) -> None:
        """Until a cycle plans every AGV with fresh data, from its solver, and commands all
        of them, with no two true bodies closer than the safety distance since we began."""
        self.ask("report", reset=True)
        c0 = self.last_cycle()

        def calm():
            ok = [s["cycle"] for s in self.statuses if s["cycle"] > c0 and s["backend"] ==
                  PLANNER["solver"] and not s["fallback"] and not s["stale"]
                  and s["message"].startswith(f"{len(IDS)} active")]
            if not ok:
                return False
            rep = self.ask("report")
            return rep["safety"]["near_misses"] == 0 and any(
                c in ok and n == len(IDS) for c, n, _ in rep["cycles"])

        self.wait(calm, timeout_s, "a calm cycle (every AGV fresh, active and commanded by "
                  "the solver's plan, none too close)")

    def observe(self, faults, cycles: int = CYCLES, clear: bool = True, settle: bool = True,
                after_cycles: int = 0) -> Observation:
        """Settle, then ``faults`` (AGV -> fault changes, or a function giving them after
        settling) for ``cycles`` cycles, then every fault off (and ``after_cycles`` more
        cycles observed in ``after``)."""
        if settle:
            self.settle()
        faults = faults() if callable(faults) else faults
        self.ask("report", reset=True)
        c0, d0 = self.last_cycle(), len(self.diags)
        done = [self.ask("fault", agv=a, **ch)["done"] for a, ch in faults.items()]
        self.wait_cycles(cycles)
        obs = Observation(self.ask("report"), [s for s in self.statuses if s["cycle"] > c0],
                          self.diags[d0:], done)
        if clear:
            self.ask("clear")
        if after_cycles:
            self.ask("report", reset=True)
            c1, d1 = self.last_cycle(), len(self.diags)
            self.wait_cycles(after_cycles)
            obs.after = Observation(self.ask("report"), [s for s in self.statuses
                                                         if s["cycle"] > c1], self.diags[d1:])
        print(json.dumps({"faults": faults, **obs.summary(), "after": obs.after and
                          obs.after.summary()}, default=str)[:5000])
        self.untangle()
        return obs

    def untangle(self) -> None:
        """Put every AGV that is closer than the safety distance to another back on its
        route, far from the others (a collision would otherwise last for good)."""
        poses = self.ask("truth")["poses"]
        safety = paper()[0].params.safety_distance_m
        keys = sorted(k for k in poses if "#" not in k)
        for i, a in enumerate(keys):
            for b in keys[i + 1:]:
                pa, pb = poses[a], poses[b]
                if math.hypot(pa[0] - pb[0], pa[1] - pb[1]) < safety - 1e-6:
                    back_on_route(self, b)
                    poses = self.ask("truth")["poses"]


def no_near_miss(obs: Observation) -> None:
    s = obs.report["safety"]
    assert s["checks"] > 10, s
    assert s["near_misses"] == 0 and s["contacts"] == 0, s["violations"][:5]


def named_with(obs: Observation, agv: str, words: str) -> bool:
    """Some status message or diagnostics value names ``agv`` together with ``words``."""
    pat = re.compile(words, re.I)
    return any(agv in line and pat.search(line) for line in obs.text().splitlines())


_PLANT: list = []


def paper():
    """(plant, cells as the emulator cuts them, routes) of the paper plant, loaded once."""
    if not _PLANT:
        from agv_fleet_manager.core import CellGraph, RouteDatabase, load_plant

        plant = load_plant(PAPER)
        cells = CellGraph(plant, plant.params.speed_mps * 1.0)
        _PLANT.extend([plant, cells, RouteDatabase(cells)])
    return tuple(_PLANT)


def back_on_route(e: Emulator, agv: str) -> None:
    """Jump ``agv`` to the lane cell of its own route farthest from every other body."""
    plant, cells, routes = paper()
    route = next(f.route for f in plant.fleet if f.agv_id == agv)
    poses = e.ask("truth")["poses"]
    others = [p for k, p in poses.items() if k != agv]

    def room(c):
        x, y = cells.xy[c]
        return min(math.hypot(x - p[0], y - p[1]) for p in others)

    c = max(routes.loop(route), key=room)
    e.ask("fault", agv=agv, jump=[float(cells.xy[c, 0]), float(cells.xy[c, 1])])
