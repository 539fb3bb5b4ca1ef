"""The parts of ``benchmarks/node_load.py``: the plant and parameter files of a case, the run
(warm-up, the measured window, the emulators' reports merged), the planner's profile."""

from __future__ import annotations

import json
import math
import os
import queue
import re
import subprocess
import sys
import time
from collections import defaultdict
from pathlib import Path

import numpy as np

from agv_fleet_manager.ros import processes
from agv_fleet_manager.sim.emulator_metrics import percentiles_ms


def parse_param(text: str) -> tuple[str, object]:
    """``name=value`` (a number, true/false or a string) for ``-p``."""
    name, eq, raw = text.partition("=")
    if not eq or not name:
        raise SystemExit(f"-p {text!r}: give NAME=VALUE, e.g. -p state_sync_timeout_s=0.05")
    low = raw.lower()
    if low in ("true", "false"):
        return name, low == "true"
    for conv in (int, float):
        try:
            return name, conv(raw)
        except ValueError:
            pass
    return name, raw


def warehouse_case(n: int, seed: int, tmp: Path) -> tuple[Path, dict, dict]:
    """(plant file, AGV -> start node, AGV -> goal station) for ``n`` AGVs: a warehouse with
    about 12 aisle nodes per AGV (as ``benchmarks/scale.py``), starts 2 m apart, each goal a
    pick node at least 15 m away with a station added at it."""
    import yaml

    from agv_fleet_manager.core.generators import warehouse_plant
    from agv_fleet_manager.sim.scenarios import separated_starts

    k = max(2, int(np.ceil(np.sqrt(12 * n / 13.0))))
    plant = warehouse_plant(k + k % 2, k + k % 2, 8, 3)
    starts = separated_starts(plant, n, 2.0, seed)
    rng = np.random.default_rng(seed)
    picks = sorted(v for v, d in plant.graph.nodes(data=True) if d["pick"])
    goals = {}
    for a, s in starts.items():
        sx, sy = plant.xy(s)
        for _ in range(100):
            g = picks[int(rng.integers(len(picks)))]
            gx, gy = plant.xy(g)
            if abs(gx - sx) + abs(gy - sy) >= 15.0:
                break
        goals[a] = "s" + g.replace(",", "_")
    stations = {g: g[1:].replace("_", ",") for g in goals.values()}
    doc = {"name": plant.name, "description": "node_load benchmark warehouse",
           "params": {"speed_mps": 0.5, "safety_distance_m": 1.5},
           "nodes": [{"id": v, "x": d["x"], "y": d["y"]} for v, d in plant.graph.nodes(data=True)],
           "lanes": [{"from": u, "to": v} for u, v in plant.graph.edges],
           "stations": [{"id": s, "node": v} for s, v in sorted(stations.items())]}
    path = tmp / "warehouse_plant.yaml"
    path.write_text(yaml.safe_dump(doc, default_flow_style=None, width=4096, sort_keys=False))
    return path, starts, goals


def params_file(path: Path, node: str, params: dict) -> Path:
    """A ROS 2 parameters file for node ``node``."""
    import yaml

    path.write_text(yaml.safe_dump({node: {"ros__parameters": params}}, width=4096))
    return path


def _tree_rss_mb(pid: int) -> tuple[float, float]:
    """(RSS of ``pid`` and its descendants, peak RSS of ``pid`` itself), MB, from /proc."""
    kids: dict[int, list[int]] = defaultdict(list)
    for d in Path("/proc").glob("[0-9]*"):
        try:
            kids[int((d / "stat").read_text().rsplit(")", 1)[1].split()[1])].append(int(d.name))
        except (OSError, IndexError, ValueError):
            continue
    rss = hwm = 0.0
    todo = [pid]
    while todo:
        p = todo.pop()
        todo += kids.get(p, [])
        try:
            st = dict(ln.split(":", 1) for ln in Path(f"/proc/{p}/status").read_text()
                      .splitlines() if ":" in ln)
        except OSError:
            continue
        rss += int(st.get("VmRSS", "0 kB").split()[0]) / 1024
        if p == pid:
            hwm = int(st.get("VmHWM", "0 kB").split()[0]) / 1024
    return round(rss, 1), round(hwm, 1)


class Run:
    """The emulators' JSON lines (statuses from the first), warm-up and measured window."""

    def __init__(self, emulators, fleet, n: int):
        self.procs, self.fleet, self.n = emulators, fleet, n
        self.readers = [processes.JsonLines(p.popen.stdout) for p in emulators]
        self.statuses: list[dict] = []
        self.timer_late: list[float] = []  # s, per cycle (the planner's diagnostics)
        self.out_s: list[float] = []  # s, per published cycle: due -> its commands published
        # s, per published cycle: (due -> plan ready, ready -> commands built, built -> out)
        self.phases: list[tuple[float, float, float]] = []
        self._id = 0

    def _pump(self, k: int, timeout_s: float, want=None):
        """Take reader ``k``'s events for up to ``timeout_s`` (or until one has id
        ``want``, which is returned)."""
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            try:
                ev = self.readers[k].get(min(0.5, max(0.01, end - time.monotonic())))
            except queue.Empty:
                dead = [p.name for p in self.fleet.dead()]
                if dead:
                    raise RuntimeError(f"{dead} exited; logs in {self.fleet.log_dir}") from None
                continue
            if ev is None:
                raise RuntimeError(f"emulator {k} exited; logs in {self.fleet.log_dir}")
            if k == 0 and ev.get("event") == "status":
                self.statuses.append(ev)
            if k == 0 and ev.get("event") == "diagnostics" and "cycle_timer_late_s" in (
                    ev.get("values") or {}):
                self.timer_late.append(float(ev["values"]["cycle_timer_late_s"]))
                v = ev["values"]
                if "commands_out_s" in v:
                    self.out_s.append(float(v["commands_out_s"]) - float(v["cycle_due_s"]))
                keys = ("cycle_due_s", "plan_ready_s", "commands_built_s", "commands_out_s")
                if all(key in v for key in keys):
                    due, ready, built, out = (float(v[key]) for key in keys)
                    self.phases.append((ready - due, built - ready, out - built))
            if want is not None and ev.get("id") == want:
                return ev
        if want is not None:
            raise RuntimeError(f"no answer from emulator {k} in {timeout_s} s")
        return None

    def ask(self, k: int, timeout_s: float = 60.0, **cmd) -> dict:
        self._id += 1
        p = self.procs[k].popen
        p.stdin.write(json.dumps({**cmd, "id": self._id}) + "\n")
        p.stdin.flush()
        return self._pump(k, timeout_s, self._id)

    def warm_up(self, timeout_s: float) -> dict:
        """Until a status shows every AGV with its task (or ``timeout_s``)."""
        t0 = time.monotonic()
        while time.monotonic() - t0 < timeout_s:
            self._pump(0, 1.0)
            last = next((s for s in reversed(self.statuses) if s["cycle"] > 0), None)
            if last is not None and last["without_task"] == 0 and last["cycle"] >= 2:
                break
        last = next((s for s in reversed(self.statuses) if s["cycle"] > 0), {})
        return {"s": round(time.monotonic() - t0, 1), "cycle": last.get("cycle"),
                "without_task": last.get("without_task")}

    def measure(self, duration_s: float, planner) -> dict:
        for k in range(len(self.readers)):
            self.ask(k, cmd="report", reset=True)
        cpu0, udp0, w0 = processes.process_cpu_s(self.fleet), processes.udp_receive_errors(), \
            time.time()
        n0, m0, o0 = len(self.statuses), len(self.timer_late), len(self.out_s)
        p0 = len(self.phases)
        end = time.monotonic() + duration_s
        while time.monotonic() < end:
            self._pump(0, min(10.0, end - time.monotonic()))
        w1, cpu1, udp1 = time.time(), processes.process_cpu_s(self.fleet), \
            processes.udp_receive_errors()
        rss, hwm = _tree_rss_mb(planner.popen.pid)
        reps = [self.ask(k, cmd="report", samples=True) for k in range(len(self.readers))]
        out = merge(reps, [s for s in self.statuses[n0:] if s["cycle"] > 0], self.n)
        cpu = cpu1.get("planner", 0.0) - cpu0.get("planner", 0.0)
        emu = sum(v - cpu0.get(k, 0.0) for k, v in cpu1.items() if k.startswith("agv_emu"))
        out.update(window_s=round(w1 - w0, 1), window_wall_s=[w0, w1],
                   timer_late_ms=percentiles_ms(self.timer_late[m0:]),
                   due_to_published_ms=percentiles_ms(self.out_s[o0:]),
                   planner_phases_ms={k: percentiles_ms([ph[i] for ph in self.phases[p0:]])
                                      for i, k in enumerate(("due_to_ready", "ready_to_built",
                                                             "built_to_out"))},
                   planner_cpu_s=round(cpu, 1),
                   planner_cpu_pct=round(100 * cpu / max(1e-9, w1 - w0)),
                   planner_rss_mb=rss, planner_hwm_mb=hwm, emulator_cpu_s=round(emu, 1),
                   udp_receive_buffer_errors=None if udp0 is None or udp1 is None
                   else udp1 - udp0)
        return out


def whole_fleet_check(truth_files: list[Path], plant_file: Path, t0: float, t1: float
                      ) -> dict:
    """The true bodies of every emulator against each other at each truth-grid instant in
    [t0, t1] that every emulator wrote (the emulators' ``truth_file``: exact poses at the
    same instants of one clock), with the independent checker of the simulator
    (:class:`~agv_fleet_manager.sim.measure.PlaneMeter`: centres closer than the safety
    distance, bodies that touch)."""
    from agv_fleet_manager.core.plant import load_plant
    from agv_fleet_manager.sim.measure import PlaneMeter

    grid: dict[float, dict] = defaultdict(dict)
    owner: dict[str, int] = {}
    for k, path in enumerate(truth_files):
        try:
            lines = path.read_text(encoding="utf-8").splitlines()
        except OSError:
            lines = []
        keys: list[str] = []
        for ln in lines:
            try:
                row = json.loads(ln)
            except ValueError:
                continue  # a line cut short when its emulator stopped
            keys = row.get("k", keys)
            if t0 <= row["t"] <= t1 and len(row["v"]) == 3 * len(keys):
                v = row["v"]
                grid[row["t"]][k] = {a: v[3 * i:3 * i + 3] for i, a in enumerate(keys)}
                for a in keys:
                    owner[a] = k
    plant = load_plant(plant_file)
    full = sorted(t for t, per in grid.items() if len(per) == len(truth_files))
    out = {"instants": len(full), "incomplete_instants": len(grid) - len(full),
           "near": 0, "contacts": 0, "pairs_near": 0, "min_centre_m": None,
           "min_gap_m": None, "worst": []}
    if not full:
        return out
    keys = sorted(owner)
    meter = PlaneMeter(plant.params.safety_distance_m,
                       [plant.footprint(a.split("#")[0]) for a in keys])
    row_of = {a: i for i, a in enumerate(keys)}
    pairs: dict[tuple[str, str], dict] = {}
    lo_c = lo_g = math.inf
    for t in full:
        poses = {a: p for per in grid[t].values() for a, p in per.items()}
        names = list(poses)
        arr = np.array([poses[a] for a in names], dtype=float)
        inst = meter.measure(arr[:, :2], arr[:, 2], np.array([row_of[a] for a in names]))
        lo_c, lo_g = min(lo_c, inst.min_centre_m), min(lo_g, inst.min_gap_m)
        out["near"] += len(inst.near)
        out["contacts"] += len(inst.contact)
        for i, j in inst.near | inst.contact:
            a, b = sorted((names[i], names[j]))
            d = inst.centre_m[(i, j)]
            if (a, b) not in pairs or d < pairs[(a, b)]["centre_m"]:
                pairs[(a, b)] = {"t": t, "a": a, "b": b, "centre_m": round(d, 3),
                                 "gap_m": round(inst.gap_m[(i, j)], 3),
                                 "contact": (i, j) in inst.contact,
                                 "same_process": owner[a] == owner[b]}
    out.update(pairs_near=len(pairs), min_centre_m=round(lo_c, 3) if lo_c < math.inf
               else None, min_gap_m=round(lo_g, 3) if lo_g < math.inf else None,
               worst=sorted(pairs.values(), key=lambda v: v["centre_m"])[:20])
    return out


def merge(reports: list[dict], statuses: list[dict], n: int) -> dict:
    """One result from the emulators' reports and the window's planner statuses."""
    per_cycle: dict[int, list[int]] = defaultdict(lambda: [0, 0])
    per_agv: dict[str, int] = {}
    lat: dict[str, list[float]] = defaultdict(list)
    refused = near = 0
    distance = 0.0
    violations, refusals = [], []
    jumps = {"count": 0, "back_count": 0, "max_back_m": 0.0, "max_fwd_m": 0.0}
    for r in reports:
        t = r["teleport"]
        jumps = {k: (max if k.startswith("max") else sum)((jumps[k], t[k])) for k in jumps}
        for c, k, h in r["cycles"]:
            per_cycle[c][0] += k
            per_cycle[c][1] += h
        per_agv.update(r["commands"]["per_agv"])
        for key, v in r["latency_samples_s"].items():
            lat[key] += v
        refused += r["commands"]["refused"]
        near += r["safety"]["near_misses"]
        distance += r.get("distance_m", 0.0)
        violations += r["safety"]["violations"][:5]
        refusals += r["commands"]["refusals"][:3]
    late = [s for s in statuses if "late_tolerance_s" in s["fallback"]]
    pub = [s["cycle"] for s in statuses if s not in late]
    reached = [per_cycle.get(c, [0, 0])[0] for c in pub]
    names = {"used_state": "used_state_to_command", "every_state": "state_to_next_command",
             "instant": "instant_to_command", "dds_cb": "dds_to_callback",
             "due": "due_to_command", "after_instant": "plan_instant_to_command"}
    cmds = sum(per_agv.values())
    return {
        "cycles": {"seen": len(statuses), "published": len(pub), "late": len(late),
                   "hold": sum(s["backend"] == "hold" for s in statuses),
                   "commanded_min": min(reached, default=0),
                   "commanded_max": max(reached, default=0),
                   "without_task_max": max((s["without_task"] for s in statuses), default=0)},
        "commands": cmds, "commands_per_agv_per_cycle": cmds / max(1, n * len(statuses)),
        "never_commanded": sum(v == 0 for v in per_agv.values()),
        "latency_ms": {k: percentiles_ms(lat[v]) for k, v in names.items()},
        "taken_after_instant": {"commands": sum(x > 0 for x in lat["plan_instant_to_command"]),
                                "of": len(lat["plan_instant_to_command"])},
        "status_delay_ms": percentiles_ms([s["recv"] - s["instant"] for s in statuses]),
        "solve_ms": percentiles_ms([s["solve_time_s"] for s in statuses]),
        "refused": refused, "near_misses": near, "violations": violations[:10],
        "distance_m": round(distance, 1),
        "mock_jumps_on_command": jumps,
        "refusals": refusals[:6],
        "fallbacks": sorted({s["fallback"][:80] for s in statuses if s["fallback"]})[:5],
    }


# -- profile --------------------------------------------------------------------------------

#: (part, pattern on a frame "function (file:line)"), most specific first: a sample counts
#: for the first part one of whose patterns matches any frame of its stack.
PARTS = (
    ("callbacks: AgvState (convert + track)", r"\b_on_state \(.*planner_node"),
    ("callbacks: Task", r"\b_on_task \(.*planner_node"),
    ("callbacks: timer, parameters", r"\b(_on_timer|_validate_params|_apply_params) \("),
    ("cycle: graph query (unknown AGVs)", r"\b_unknown_topics \("),
    ("cycle: wait for states (wake-ups)", r"\bwait_fresh \("),
    ("cycle: validation", r"core/validator\.py"),
    ("cycle: solve", r"agv_fleet_manager/solvers/|\b_solve \("),
    ("cycle: problem build", r"core/(problem|clearance|conflicts|candidates)\.py"),
    ("cycle: snapshot", r"control/tracking\.py|\bcycle_snapshot \("),
    ("cycle: coordination rules", r"control/(coordination|detours|maneuver|blocks)"),
    ("cycle: build commands", r"\bbuild_commands \("),
    ("cycle: publish status + diagnostics", r"\b_publish_status \("),
    ("cycle: publish commands", r"\b(publish|command_msg) \("),
    ("cycle: other", r"\b_run_cycle \(|control/(fleet|cycle|optimising)\.py"),
    ("executor: wait sets (entities, events)", r"rclpy/(executors|event_handler|waitable|"
     r"callback_groups|wait_set)\.py"),
)


def start_py_spy(pid: int, duration_s: float, rate: int, tmp: Path):
    out = tmp / "planner_profile.txt"
    exe = str(Path(sys.executable).parent / "py-spy")
    p = subprocess.Popen([exe, "record", "-p", str(pid), "-d", str(int(duration_s)), "-r",
                          str(rate), "-f", "raw", "-o", str(out), "--nonblocking", "--gil",
                          "--subprocesses"], stdout=subprocess.DEVNULL,
                         stderr=subprocess.PIPE, text=True)
    return p, out


def profile_summary(spy, cycles: int, rate: int, cpu_s: float) -> dict:
    """The planner's samples (py-spy ``--gil``: the thread holding the GIL) by part: share,
    and ms of the planner's CPU time (``cpu_s``, from /proc) per cycle at that share. The
    first frame (the process) is not matched; the most frequent leaf frames of the samples
    no part claims are listed under ``other_leaves``."""
    p, out = spy
    try:
        _, err = p.communicate(timeout=120)
    except subprocess.TimeoutExpired:
        p.kill()
        _, err = p.communicate()
    if not out.exists():
        return {"error": f"py-spy wrote nothing: {(err or '')[-300:]}"}
    rules = [(name, re.compile(pat)) for name, pat in PARTS]
    counts: dict[str, int] = defaultdict(int)
    other: dict[str, int] = defaultdict(int)
    for line in out.read_text(errors="replace").splitlines():
        stack, _, num = line.rpartition(" ")
        if not num.isdigit():
            continue
        frames = stack.split(";")[1:]
        part = next((nm for nm, rx in rules if any(rx.search(f) for f in frames)), "other")
        counts[part] += int(num)
        if part == "other" and frames:
            other[frames[-1][:90]] += int(num)
    total = sum(counts.values()) or 1
    return {"samples": total, "rate_hz": rate, "cycles": cycles, "cpu_s": cpu_s, "parts": {
        k: {"pct": round(100 * v / total, 1),
            "ms_per_cycle": round(1000 * cpu_s * v / total / cycles, 1)}
        for k, v in sorted(counts.items(), key=lambda kv: -kv[1])},
        "other_leaves": sorted(other.items(), key=lambda kv: -kv[1])[:5]}


def profile_table(prof: dict) -> str:
    if "error" in prof:
        return f"  profile: {prof['error']}"
    lines = [f"  planner profile (py-spy --gil, {prof['samples']} samples at {prof['rate_hz']} "
             f"Hz; ms/cycle = share x {prof['cpu_s']} CPU s / {prof['cycles']} cycles):"]
    for k, v in prof["parts"].items():
        lines.append(f"    {k:<42} {v['pct']:5.1f} %  {v['ms_per_cycle']:8.1f} ms/cycle")
    lines.append(f"    other, top leaves: {prof['other_leaves'][:3]}")
    return "\n".join(lines)


def machine_line() -> str:
    load = os.getloadavg() if hasattr(os, "getloadavg") else ("?",)
    return (f"{os.cpu_count()} CPUs, load {', '.join(f'{x:.1f}' for x in load)}, Python "
            f"{sys.version.split()[0]}")
