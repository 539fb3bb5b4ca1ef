"""Bad input, at random (issue 15 item 7): malformed and random state reports, tasks, planner
parameters, plant files and bags never crash what reads them; each is refused with a reason
that names the bad value (the documented error type, or an InputProblem / rejected task),
and after any run of bad state reports the fleet manager still plans cycles whose plans pass
the independent validator."""

from __future__ import annotations

import copy
import dataclasses
import functools
import json
import math
import random
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from agv_fleet_manager.control.factory import make_fleet_manager
from agv_fleet_manager.control.messages import (
    STATUS_MOVING,
    InputProblem,
    StateReport,
    TaskSpec,
)
from agv_fleet_manager.control.params import (
    PLANNER_PARAMS,
    PlannerNodeConfig,
    planner_config_from_params,
)
from agv_fleet_manager.control.task_board import TaskState, TransitionError
from agv_fleet_manager.control.task_desk import TaskDesk
from agv_fleet_manager.core import CellGraph, PlanValidator, load_plant
from agv_fleet_manager.core.plant import Plant, PlantFileError

from .conftest import PAPER, ROOT

SETTINGS = settings(max_examples=40, deadline=None,
                    suppress_health_check=[HealthCheck.too_slow])
NAN, INF = math.nan, math.inf
SPECIAL = [NAN, INF, -INF, -0.0, 1e-300, -1e9, 1e12]
PLANTS = sorted((ROOT / "config/plants").glob("*.yaml"))


def _floats(lo: float, hi: float):
    """Finite floats in [lo, hi], and the special ones (NaN, +-inf, ...)."""
    return st.one_of(st.floats(lo, hi), st.sampled_from(SPECIAL))


# -- the fleet (paper plant, greedy controller: fast and deterministic) -----------------------


@functools.lru_cache(maxsize=2)
def _world(detours: bool = True):
    plant = load_plant(PAPER)
    ids = [f.agv_id for f in plant.fleet]
    cfg = planner_config_from_params({"solver": "greedy", "detours": detours}, plant.params,
                                     ids)
    cells = CellGraph(plant, cfg.planning.cell_length_m)
    validator = PlanValidator(cells, cfg.planning.safety_distance_m, cfg.planning.speed_mps,
                              cfg.planning.dt_s)
    return plant, ids, cfg, cells, validator


def _at_node(cells, node: str, agv: str, t: float) -> StateReport:
    x, y = cells.xy[cells.node_cell[node]]
    return StateReport(agv, t, float(x), float(y), 0.0, STATUS_MOVING)


# -- 1. state reports -------------------------------------------------------------------------

PROBLEM_KINDS = {"malformed", "off_plant", "unknown_agv", "off_route", "bad_task", "agv_error",
                 "future_stamp", "past_stamp", "duplicate_id", "non_compliant"}
#: kinds that depend only on the report (and the host's clock), not on what came before
STATELESS = {"malformed", "unknown_agv", "off_plant", "future_stamp", "past_stamp"}


def _shows(value, detail: str) -> bool:
    """``detail`` names ``value`` (as the messages write numbers: repr, or 2 or 3 decimals)."""
    forms = {repr(value), str(value)}
    if isinstance(value, float) and math.isfinite(value):
        forms |= {f"{value:.3f}", f"{value:.2f}", f"{value:g}"}
    return any(f in detail for f in forms)


def _faults(r: StateReport, topic: str | None, now_s: float | None, ids, cells, cfg):
    """(must, maybe): what is wrong with ``r`` by the documented rules, each as the values
    the refusal may name; ``maybe`` holds those too close to a limit to be sure about."""
    must, maybe = [], []
    nums = {"stamp": r.stamp_s, "x": r.x, "y": r.y, "speed": r.speed_mps}
    bad_num = [v for v in nums.values() if not math.isfinite(v)]
    if not r.agv_id:
        must.append(("agv_id",))
    if topic is not None and topic != r.agv_id:
        must.append((repr(topic), repr(r.agv_id)))
    if bad_num:
        must.append(tuple(repr(v) for v in bad_num))
    if not all(math.isfinite(q) for q in r.quaternion):
        must.append(tuple(repr(q) for q in r.quaternion if not math.isfinite(q)))
    if math.isfinite(r.stamp_s) and r.stamp_s < 0:
        must.append((r.stamp_s,))
    if math.isfinite(r.speed_mps) and r.speed_mps < 0:
        must.append((r.speed_mps,))
    if r.status not in range(5):
        must.append((r.status,))
    if must:
        return must, maybe
    if r.agv_id not in ids and (topic is None or topic not in ids):
        must.append((repr(r.agv_id),))
    if now_s is not None:
        ahead = r.stamp_s - now_s
        if ahead > cfg.planning.period_s + 5 or -ahead > 60:
            must.append((r.stamp_s,))
        elif ahead > cfg.planning.period_s or -ahead > 29:
            maybe.append((r.stamp_s,))
    if not must:  # brute force, not the tracker's KD tree
        d = float(np.hypot(cells.xy[:, 0] - r.x, cells.xy[:, 1] - r.y).min())
        tol = cfg.off_plant_tolerance_m
        if d > tol + 1e-6:
            (must if r.agv_id in ids or topic in ids else maybe).append((r.x, r.y))
        elif d > tol - 1e-6:
            maybe.append((r.x, r.y))
    return must, maybe


def _check_answer(p, r: StateReport, topic, now_s, world) -> bool:
    """The answer to one report against the documented rules; True when it was taken."""
    plant, ids, cfg, cells, _ = world
    must, maybe = _faults(r, topic, now_s, ids, cells, cfg)
    if p is None:
        assert not must, f"{r} (topic {topic!r}, now {now_s}) taken, but {must}"
        return True
    assert isinstance(p, InputProblem), p
    assert p.kind in PROBLEM_KINDS, p
    assert isinstance(p.detail, str) and p.detail and isinstance(p.agv_id, str), p
    if must or (maybe and p.kind in STATELESS):
        named = [vals for vals in must + maybe if any(
            (v in p.detail) if isinstance(v, str) else _shows(v, p.detail) for v in vals)]
        assert named, f"{p} names none of {must + maybe}"
    else:
        assert p.kind not in STATELESS, f"{r} refused as {p}"
    return False


def _reports(ids, cells):
    node_xy = [tuple(float(v) for v in cells.xy[c]) for c in cells.node_cell.values()]
    near = st.tuples(st.sampled_from(node_xy), st.floats(-0.8, 0.8), st.floats(-0.8, 0.8)).map(
        lambda a: (a[0][0] + a[1], a[0][1] + a[2]))
    anywhere = st.tuples(_floats(-1e300, 1e300), _floats(-1e300, 1e300))
    return st.fixed_dictionaries({
        "agv_id": st.one_of(st.sampled_from(ids), st.sampled_from(
            ["", "nobody", ids[0] + " ", ids[0].upper(), "agv01/state"]), st.text(max_size=6)),
        "topic": st.sampled_from(["none", "same", "other"]),
        "other": st.sampled_from(ids),
        "xy": st.one_of(near, near, anywhere),
        "stamp_offset": st.one_of(st.just(0.0), _floats(-100.0, 100.0)),
        "speed": st.one_of(st.floats(0, 2), _floats(-1e150, 1e150)),
        "status": st.one_of(st.integers(0, 4), st.integers(0, 255), st.integers(-3, 300)),
        "quaternion": st.one_of(st.just((0.0, 0.0, 0.0, 1.0)), st.just((0.0,) * 4),
                                st.tuples(*[_floats(-2.0, 2.0)] * 4)),
        "task_id": st.text(max_size=4),
        "clock": st.booleans(),
        "advance_s": st.sampled_from([0.0, 0.5, 1.0, 3.0]),
        "plan": st.integers(0, 5),
    })


def _state_report(d: dict, t: float) -> tuple[StateReport, str | None, float | None]:
    r = StateReport(d["agv_id"], t + d["stamp_offset"], d["xy"][0], d["xy"][1], d["speed"],
                    d["status"], d["quaternion"], d["task_id"])
    topic = {"none": None, "same": d["agv_id"], "other": d["other"]}[d["topic"]]
    return r, topic, (t if d["clock"] else None)


def _plan_and_validate(fm, t: float, cycle: int, world, require_all: bool):
    cfg, validator = world[2], world[4]
    dec = fm.plan_cycle(t, cycle, stale_after_s=cfg.stale_after_s, deadline_s=5.0,
                        require_all=require_all)
    if dec.outcome is not None:
        v = validator.validate(dec.snapshot.snapshot, dec.outcome.plan.trajectories,
                               allow_preexisting=True)
        assert v.ok, f"cycle {cycle}: {v.summary()}"
    return dec


@pytest.mark.unit
@settings(max_examples=50, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data(), detours=st.booleans(), tasks=st.sets(st.integers(0, 9)),
       require_all=st.booleans())
def test_random_state_reports_are_refused_by_name_and_plans_stay_valid(data, detours, tasks,
                                                                       require_all):
    world = _world(detours)
    plant, ids, cfg, cells, _ = world
    fm = make_fleet_manager(cfg, plant, cells)
    try:
        for k in tasks:
            f = plant.fleet[k]
            assert fm.set_task(TaskSpec(f"t-{f.agv_id}", f.agv_id, route=f.route)) is None
        steps = data.draw(st.lists(_reports(ids, cells), min_size=1, max_size=25))
        t, cycle, taken = 100.0, 0, False
        for d in steps:
            r, topic, now_s = _state_report(d, t)
            p = fm.report_state(r, topic, now_s)
            taken |= _check_answer(p, r, topic, now_s, world) and (topic or r.agv_id) in ids
            t += d["advance_s"]
            if d["plan"] == 0:
                cycle += 1
                _plan_and_validate(fm, t, cycle, world, require_all)
        # after all that, the manager still plans (for everyone it heard of, validly)
        dec = _plan_and_validate(fm, t + cfg.planning.period_s, cycle + 1, world, False)
        assert dec.outcome is not None or not taken
    finally:
        fm.shutdown()


#: one report per refusal, (report fields, topic, host clock); the paper plant's agv01
_AGV = "agv01"
_REFUSALS = {
    "empty_id": (dict(agv_id=""), None, None),
    "unknown_id": (dict(agv_id="agv99"), None, None),
    "other_topic": (dict(), "agv02", None),
    "nan_x": (dict(x=NAN), None, None),
    "inf_speed": (dict(speed_mps=INF), None, None),
    "negative_speed": (dict(speed_mps=-0.5), None, None),
    "bad_status": (dict(status=9), None, None),
    "nan_quaternion": (dict(quaternion=(0.0, 0.0, NAN, 1.0)), None, None),
    "negative_stamp": (dict(stamp_s=-4.0), None, None),
    "future_stamp": (dict(stamp_s=500.0), None, 100.0),
    "past_stamp": (dict(stamp_s=20.0), None, 100.0),
    "off_plant": (dict(x=5.0, y=5.0), None, None),
}
def _refusal_case(name):
    return pytest.param(name, id=name)


@pytest.mark.unit
@pytest.mark.parametrize("name", [_refusal_case(n) for n in _REFUSALS])
def test_each_refused_state_names_the_bad_value_and_says_a_fix(name):
    world = _world()
    plant, ids, cfg, cells, _ = world
    fm = make_fleet_manager(cfg, plant, cells)
    try:
        fields, topic, now_s = _REFUSALS[name]
        start = plant.fleet[0].start
        r = _at_node(cells, start, _AGV, 100.0)
        r = dataclasses.replace(r, **fields)
        p = fm.report_state(r, topic, now_s)
        assert p is not None, f"{name}: {r} was taken"
        assert not _check_answer(p, r, topic, now_s, world)
        # a fix: what to do after the problem (';'), or the values that are allowed
        assert ";" in p.detail or "one of" in p.detail, f"{name}: no fix in {p.detail!r}"
        # and the AGV is planned again after a good report
        assert fm.report_state(_at_node(cells, start, _AGV, 101.0), now_s=101.0) is None
        assert _plan_and_validate(fm, 101.0, 1, world, False).outcome is not None
    finally:
        fm.shutdown()


@pytest.mark.unit
def test_a_pose_at_a_huge_coordinate_is_off_plant():
    world = _world()
    plant, ids, cfg, cells, _ = world
    fm = make_fleet_manager(cfg, plant, cells)
    try:
        p = fm.report_state(StateReport(_AGV, 1.0, 1e300, 0.0), now_s=1.0)
        assert p is not None and p.kind == "off_plant" and _shows(1e300, p.detail), p
    finally:
        fm.shutdown()


try:  # the message path needs agv_fleet_msgs (scripts/build_msgs.sh, scripts/ros_env.sh)
    from agv_fleet_msgs.msg import AgvState

    from agv_fleet_manager.ros import convert
except ImportError:
    convert = AgvState = None


@pytest.mark.logic
@pytest.mark.skipif(AgvState is None, reason="agv_fleet_msgs is not built or not on the path "
                    "(scripts/build_msgs.sh; source scripts/ros_env.sh)")
@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data())
def test_random_agv_state_messages_convert_and_are_refused_by_name(data):
    world = _world()
    plant, ids, cfg, cells, _ = world
    d = data.draw(_reports(ids, cells))
    sec = data.draw(st.one_of(st.integers(0, 200), st.integers(-2**31, 2**31 - 1)))
    nanosec = data.draw(st.integers(0, 2**32 - 1))
    m = AgvState()
    m.header.stamp.sec, m.header.stamp.nanosec = sec, nanosec
    m.agv_id, m.task_id = d["agv_id"], d["task_id"]
    m.pose.position.x, m.pose.position.y = d["xy"]
    (m.pose.orientation.x, m.pose.orientation.y, m.pose.orientation.z,
     m.pose.orientation.w) = d["quaternion"]
    m.speed_mps, m.status = d["speed"], d["status"] % 256
    r = convert.state_report_from_msg(m)
    assert r.agv_id == m.agv_id and r.status == m.status and r.task_id == m.task_id
    assert r.stamp_s == pytest.approx(sec + nanosec * 1e-9)
    for got, want in ((r.x, d["xy"][0]), (r.y, d["xy"][1]), (r.speed_mps, d["speed"])):
        assert got == want or (math.isnan(got) and math.isnan(want))
    fm = make_fleet_manager(cfg, plant, cells)
    try:
        topic = {"none": None, "same": r.agv_id, "other": d["other"]}[d["topic"]]
        now_s = float(sec) if d["clock"] else None
        _check_answer(fm.report_state(r, topic, now_s), r, topic, now_s, world)
        _plan_and_validate(fm, r.stamp_s if math.isfinite(r.stamp_s) else 0.0, 1, world, False)
    finally:
        fm.shutdown()


# -- 2. tasks ---------------------------------------------------------------------------------

_ODD = ["", " ", "x" * 300, "\x00", "ü", "dock1\n", None, 0, 1, 1.5, True, (), ("dock1",),
        b"dock1", {"a": 1}]


def _names(good):
    return st.one_of(st.sampled_from(good), st.sampled_from(good),
                     st.sampled_from(["nope", good[0].upper(), good[0] + " ", "S1"]),
                     st.text(max_size=5), st.sampled_from(_ODD))


def _random_spec(plant, ids, task_id):
    """Anything in every field."""
    stations, routes = sorted(plant.stations), sorted(plant.routes)
    station_lists = st.one_of(
        st.lists(_names(stations), max_size=4).map(tuple),
        st.lists(_names(stations), max_size=3),  # a list, not a tuple
        st.sampled_from(_ODD))
    return st.builds(
        TaskSpec, task_id=st.one_of(task_id, st.text(max_size=4), st.sampled_from(_ODD)),
        agv_id=st.one_of(st.just(""), _names(ids)), stations=st.one_of(st.just(()),
                                                                       station_lists),
        loop=st.one_of(st.booleans(), st.sampled_from([0, 1, None, "yes"])),
        route=st.one_of(st.just(""), st.just(""), _names(routes)))


@st.composite
def _task_spec(draw, plant, ids, n: int):
    """Task ``n`` of a run: a valid task (a station task, a route task or a transport order;
    its id new, or now and then an earlier one), that with one field made wrong, or anything
    at random."""
    stations, routes = sorted(plant.stations), sorted(plant.routes)
    tid = f"t{n}" if n == 0 or draw(st.integers(0, 6)) else f"t{draw(st.integers(0, n - 1))}"
    many = st.lists(st.sampled_from(stations), min_size=1, max_size=4)
    if draw(st.integers(0, 9)) == 0:  # a long tour
        many = st.lists(st.sampled_from(stations), min_size=300, max_size=600)
    kind = draw(st.sampled_from(["stations", "route", "transport"]))
    if kind == "route":
        spec = TaskSpec(tid, draw(st.sampled_from(ids)), (), draw(st.booleans()),
                        draw(st.sampled_from(routes)))
    else:
        spec = TaskSpec(tid, draw(st.sampled_from(ids)) if kind == "stations" else "",
                        tuple(draw(many)), draw(st.booleans()) if kind == "stations" else False)
    flavor = draw(st.sampled_from(["good", "one_wrong", "one_wrong", "random"]))
    if flavor == "random":
        return draw(_random_spec(plant, ids, st.just(tid)))
    if flavor == "good":
        return spec
    field = draw(st.sampled_from(["task_id", "agv_id", "stations", "stations", "stations",
                                  "loop", "route", "route"]))
    unknown = st.one_of(st.text(max_size=6), st.sampled_from(
        ["nope", "S1", "\x00", "x" * 300])).filter(lambda v: v not in stations + routes + ids)
    wrong = {
        "task_id": st.sampled_from(["", *_ODD[6:]]),
        "agv_id": st.one_of(unknown.filter(bool), st.sampled_from(_ODD[6:])),
        "stations": st.one_of(
            st.tuples(st.integers(0, len(spec.stations)), st.one_of(
                unknown, st.sampled_from(_ODD[6:]))).map(
                lambda a: spec.stations[:a[0]] + (a[1],) + spec.stations[a[0]:]),
            st.sampled_from(_ODD[6:])),
        "loop": st.sampled_from([0, 1, None, "yes", 1.0]),
        "route": st.one_of(unknown.filter(bool), st.sampled_from(_ODD[6:]),
                           st.sampled_from(routes)),
    }[field]
    return dataclasses.replace(spec, **{field: draw(wrong)})


def _task_faults(t: TaskSpec, plant, ids) -> list[tuple[str, ...]]:
    """What is wrong with ``t`` by the task interface's rules (each as what the reason may
    name); empty: it must be accepted."""
    def name(v):
        return isinstance(v, str) and v != ""

    out = []
    if not name(t.task_id):
        out.append((repr(t.task_id),))
    if not isinstance(t.agv_id, str):
        out.append((repr(t.agv_id),))
    if not isinstance(t.route, str):
        out.append((repr(t.route),))
    if not isinstance(t.loop, bool):
        out.append((repr(t.loop),))
    stations_ok = isinstance(t.stations, (tuple, list)) and all(name(s) for s in t.stations)
    if not stations_ok:
        out.append(("stations",))
    if out:
        return out
    if t.route and t.stations:
        out.append(("route", "stations"))
    if not t.route and not t.stations:
        out.append(("route", "stations"))
    if t.agv_id and t.agv_id not in ids:
        out.append((repr(t.agv_id),))
    if t.route and t.route not in plant.routes:
        out.append((repr(t.route),))
    out += [(repr(s),) for s in t.stations if s not in plant.stations]
    if not t.agv_id and t.route:
        out.append(("route",))
    if not t.agv_id and t.loop:
        out.append(("loop",))
    return out


@pytest.mark.unit
@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data())
def test_random_tasks_get_one_answer_and_rejections_name_the_value(data):
    world = _world()
    plant, ids, cfg, cells, _ = world
    fm = make_fleet_manager(cfg, plant, cells)
    desk = TaskDesk(fm)
    try:
        for f in plant.fleet:
            assert fm.report_state(_at_node(cells, f.start, f.agv_id, 0.0), now_s=0.0) is None
        accepted: dict[str, TaskSpec] = {}
        t = 0.0
        for n in range(data.draw(st.integers(1, 12))):
            spec = data.draw(_task_spec(plant, ids, n))
            ev = desk.submit(spec, t)
            assert ev.state in TaskState and isinstance(ev.reason, str)
            tid = spec.task_id
            norm = TaskSpec(tid, spec.agv_id, tuple(spec.stations), spec.loop, spec.route) \
                if isinstance(spec.stations, list) else spec
            if isinstance(tid, str) and tid in accepted:
                if accepted[tid] == norm:
                    assert ev.reason.startswith("duplicate"), ev
                else:
                    assert ev.state == TaskState.REJECTED and repr(tid) in ev.reason, ev
                continue
            faults = _task_faults(spec, plant, ids)
            if faults:
                assert ev.state == TaskState.REJECTED, (spec, ev)
                assert any(all(v in ev.reason for v in f) for f in faults), \
                    f"{ev.reason!r} names none of {faults}"
            else:
                assert ev.state == TaskState.ACCEPTED and ev.reason == "", (spec, ev)
                accepted[tid] = norm
            if data.draw(st.booleans()):
                t += cfg.planning.period_s
                desk.step(t, desk.unavailable(t, cfg.stale_after_s))
            if data.draw(st.integers(0, 4)) == 0:  # cancel anything: documented refusals only
                victim = data.draw(st.sampled_from([*accepted, "nope", ""]))
                try:
                    desk.cancel(victim, t)
                except TransitionError as exc:  # UnknownTaskError is one
                    assert repr(victim) in str(exc)
        for ev in desk.drain_events():
            assert ev.state in TaskState and isinstance(ev.reason, str)
            assert ev.reason or ev.state not in (TaskState.FAILED, TaskState.REJECTED), ev
        with pytest.raises(TypeError, match="TaskSpec"):
            desk.submit({"task_id": "t9"}, t)
    finally:
        fm.shutdown()


# -- 3. planner parameters --------------------------------------------------------------------

_SPECS = {s.name: s for s in PLANNER_PARAMS}


def _param_value(spec):
    good = [spec.default]
    if spec.range is not None:
        lo, hi = spec.range
        good += [lo, hi]
        good += [st.floats(lo, hi)] if spec.kind == "float" else [st.integers(int(lo),
                                                                            int(hi))]
    return st.one_of(
        *[g if isinstance(g, st.SearchStrategy) else st.just(g) for g in good],
        st.none(), st.booleans(), st.integers(-2**63, 2**63 - 1),
        st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=12),
        st.sampled_from(["sa", "greedy", "conventional", "/agv", "a=1,b=x", "a=1,a=2", "age",
                         "wait", "map", ""]),
        st.lists(st.sampled_from(["agv01", "agv02", "1a", "", "a b", "agv01"]), max_size=3),
        st.lists(st.integers(), max_size=2), st.dictionaries(st.text(max_size=2),
                                                             st.integers(), max_size=1))


@st.composite
def _param_values(draw):
    names = draw(st.lists(st.sampled_from(sorted(_SPECS)), min_size=1, max_size=4,
                          unique=True))
    values = {n: draw(_param_value(_SPECS[n])) for n in names}
    if draw(st.integers(0, 15)) == 0:
        values[draw(st.sampled_from(["speed", "dt", "solver_name", "DT_S"]))] = 1.0
    return values


def _effective(values, name):
    v = values.get(name, _SPECS[name].default)
    return _SPECS[name].default if v is None else v


@pytest.mark.unit
@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(values=_param_values())
@example(values={"dt_s": NAN})
@example(values={"agv_ids": ["agv01", "agv01"]})
@example(values={"time_limit_s": 3.0, "deadline_s": 2.5})
def test_random_planner_parameters_give_a_config_or_an_error_naming_one(values):
    plant, fleet = _world()[:2]
    try:
        cfg = planner_config_from_params(values, plant.params, fleet)
    except (TypeError, ValueError) as exc:
        assert any(n in str(exc) for n in values), f"{exc} names none of {sorted(values)}"
        return
    assert isinstance(cfg, PlannerNodeConfig)
    for name, spec in _SPECS.items():  # every value in its declared range, of its type
        v = _effective(values, name)
        if spec.kind in ("float", "int"):
            assert not isinstance(v, bool) and isinstance(v, (int, float)), (name, v)
            assert spec.range[0] <= v <= spec.range[1], (name, v)
        elif spec.kind == "bool":
            assert isinstance(v, bool), (name, v)
        elif spec.kind == "str":
            assert isinstance(v, str), (name, v)
    assert cfg.seed == _effective(values, "seed") and cfg.frame_id == _effective(values,
                                                                                 "frame_id")
    assert cfg.planning.dt_s == _effective(values, "dt_s")
    assert cfg.agv_ids == (tuple(_effective(values, "agv_ids")) or tuple(fleet))
    assert cfg.time_limit_s <= cfg.deadline_s <= cfg.planning.period_s \
        <= cfg.command_validity_s <= cfg.planning.horizon_s + 1e-9


@pytest.mark.unit
@pytest.mark.parametrize("values", [
    pytest.param({"dt_s": 10**400}, id="float_param_beyond_float_range"),
    pytest.param({"seed": 10**5000}, id="int_too_long_to_print"),
])
def test_huge_integers_as_parameters_are_refused_by_name(values):
    (name,) = values
    try:
        planner_config_from_params(values, _world()[0].params, ["agv01"])
    except (TypeError, ValueError) as exc:
        assert name in str(exc), exc
    else:
        pytest.fail(f"{name} = a huge integer was taken")


# -- 4. plant files ---------------------------------------------------------------------------

_YAML_CHARS = "{}[]:,-#'\"&*!|>%@` \t\n0x"
_PATHS_CACHE: dict = {}


def _all_paths(o, p=()):
    yield p
    if isinstance(o, dict):
        for k, v in o.items():
            yield from _all_paths(v, p + (k,))
    elif isinstance(o, list):
        for i, v in enumerate(o):
            yield from _all_paths(v, p + (i,))


_values = st.one_of(
    st.none(), st.booleans(), st.integers(), st.sampled_from([2**70, 10**400, -10**400]),
    st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=8),
    st.lists(st.integers(), max_size=3), st.dictionaries(st.text(max_size=3), st.integers(),
                                                         max_size=2))


@st.composite
def _mutated_plant(draw):
    """(file name, bytes): a shipped plant file (or a small MovingAI map) with mutations."""
    src = draw(st.sampled_from([*PLANTS, "grid.map"]))
    if src == "grid.map":
        name, text = "grid.map", "type octile\nheight 3\nwidth 4\nmap\n....\n.@@.\n....\n"
    else:
        name, text = "plant.yaml", src.read_text()
    kind = draw(st.sampled_from(["text", "bytes", "struct", "struct"])) \
        if name.endswith(".yaml") else draw(st.sampled_from(["text", "bytes"]))
    if kind == "struct":
        doc = yaml.safe_load(text)
        for _ in range(draw(st.integers(1, 3))):
            paths = list(_all_paths(doc))[1:]
            p = paths[draw(st.integers(0, len(paths) - 1))]
            parent = doc
            for k in p[:-1]:
                parent = parent[k]
            op = draw(st.sampled_from(["delete", "set", "set", "duplicate", "add_key"]))
            if op == "delete":
                del parent[p[-1]]
            elif op == "duplicate" and isinstance(parent, list):
                parent.insert(p[-1], copy.deepcopy(parent[p[-1]]))
            elif op == "add_key" and isinstance(parent, dict):
                parent[draw(st.sampled_from([1, "zz", 2.5, None, True]))] = parent[p[-1]]
            else:
                parent[p[-1]] = draw(_values)
        return name, yaml.safe_dump(doc).encode()
    data = text.encode()
    if kind == "bytes":
        i = draw(st.integers(0, len(data)))
        return name, data[:i] + draw(st.binary(min_size=1, max_size=16)) + data[i:]
    op = draw(st.sampled_from(["truncate", "delete_line", "duplicate_line", "char"]))
    lines = text.splitlines(True)
    i = draw(st.integers(0, len(lines) - 1))
    if op == "truncate":
        text = text[:draw(st.integers(0, len(text)))]
    elif op == "delete_line":
        text = "".join(lines[:i] + lines[i + 1:])
    elif op == "duplicate_line":
        text = "".join(lines[:i + 1] + lines[i:])
    else:
        j = draw(st.integers(0, len(text) - 1))
        text = text[:j] + draw(st.sampled_from(_YAML_CHARS)) + text[j + 1:]
    return name, text.encode()


def _load(name: str, content: bytes):
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / name
        path.write_bytes(content)
        try:
            return path, load_plant(path), None
        except PlantFileError as exc:
            return path, None, exc


def _check_plant_or_error(path, plant, exc):
    if exc is not None:
        assert exc.source == str(path) and str(path) in str(exc), exc
        assert isinstance(exc.where, str) and exc.where and exc.problem, exc
        assert len(str(exc)) < 2000, f"an unreadable message: {str(exc)[:200]}..."
        return
    assert isinstance(plant, Plant)
    g = plant.graph
    assert g.number_of_nodes() and g.number_of_edges()
    assert all(math.isfinite(g.nodes[n]["x"]) and math.isfinite(g.nodes[n]["y"]) for n in g)
    assert all(n in g for n in plant.stations.values())
    assert all(f.route in plant.routes and f.start in plant.routes[f.route].nodes
               for f in plant.fleet)


@pytest.mark.unit
@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(case=_mutated_plant())
def test_mutated_plant_files_load_or_are_refused_naming_the_file(case):
    _check_plant_or_error(*_load(*case))


#: 10**9 x's through nine anchors (under params, read after everything else)
_BILLION_LAUGHS = "params:\n  a: &a [x, x, x, x, x, x, x, x, x, x]\n" + "".join(
    f"  {b}: &{b} [{', '.join([f'*{a}'] * 10)}]\n" for a, b in zip("abcdefgh", "bcdefghi"))


@pytest.mark.unit
@pytest.mark.parametrize("content, where", [
    pytest.param(b"\x00\xff\xfe\xd0\x80", "file", id="binary"),
    pytest.param(b"name: x\nnodes: [{id: a, x: 0, y: 0}]\nlanes: []\nwhen: 2024-13-45\n",
                 "YAML", id="impossible_date"),
    pytest.param(("nodes: " + "[" * 1000).encode(), "YAML", id="nested_too_deep"),
    pytest.param(b"nodes: [{id: 0x" + b"f" * 5000 + b", x: 0, y: 0}]\n", "nodes[0].id",
                 id="integer_id_too_long_to_print"),
    pytest.param((_BILLION_LAUGHS + "nodes: [*i]\n").encode(), "nodes[0]",
                 id="billion_laughs_in_a_message"),
    pytest.param((_BILLION_LAUGHS + "name: *i\n").encode(), "name",
                 id="billion_laughs_as_a_name"),
])
def test_pathological_plant_files_are_refused_quickly_by_name(content, where):
    t0 = time.perf_counter()
    path, plant, exc = _load("plant.yaml", content)
    assert exc is not None and exc.where == where, (plant, exc)
    _check_plant_or_error(path, plant, exc)
    assert time.perf_counter() - t0 < 5.0


def _doc(src: Path) -> dict:
    return yaml.safe_load(src.read_text())


@st.composite
def _one_wrong_field(draw):
    """(document, the field's path in the messages) with one field made wrong: a number
    field not a finite number, or an id that repeats an earlier one."""
    doc = _doc(draw(st.sampled_from(PLANTS)))
    kind = draw(st.sampled_from(["number", "number", "duplicate"]))
    if kind == "number":
        fields = [("nodes", i, k) for i in range(len(doc["nodes"])) for k in ("x", "y")] + \
            [("params", None, k) for k in doc.get("params", {})]
        section, i, key = draw(st.sampled_from(fields))
        bad = draw(st.one_of(st.text(max_size=5), st.lists(st.integers(), max_size=2),
                             st.sampled_from([None, True, NAN, INF, -INF, 10**400, {}])))
        if section == "params":
            doc["params"][key] = bad
            return doc, f"params.{key}"
        doc[section][i][key] = bad
        return doc, f"{section}[{i}].{key}"
    sections = [s for s in ("nodes", "stations", "routes", "fleet") if len(doc.get(s, [])) > 1]
    section = draw(st.sampled_from(sections))
    i = draw(st.integers(1, len(doc[section]) - 1))
    j = draw(st.integers(0, i - 1))
    doc[section][i]["id"] = doc[section][j]["id"]
    return doc, f"{section}[{i}].id"


@pytest.mark.unit
@SETTINGS
@given(case=_one_wrong_field())
def test_one_wrong_field_is_refused_naming_that_field(case):
    doc, where = case
    path, plant, exc = _load("plant.yaml", yaml.safe_dump(doc).encode())
    assert exc is not None, f"{where} made wrong, but the plant loaded"
    _check_plant_or_error(path, plant, exc)
    assert exc.where == where, exc
    assert ("duplicate" if where.endswith(".id") else "number") in exc.problem, exc


@pytest.mark.unit
def test_far_flung_coordinates_load_quickly():
    """A node at 1e12 m used to make the crossing check walk 1e11 buckets."""
    doc = _doc(ROOT / "config/plants/two_way_aisle.yaml")
    doc["nodes"][0]["x"] = 1e12
    t0 = time.perf_counter()
    path, plant, exc = _load("plant.yaml", yaml.safe_dump(doc).encode())
    assert time.perf_counter() - t0 < 5.0
    _check_plant_or_error(path, plant, exc)


# -- 5. bags ----------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def bags_io():
    pytest.importorskip("rosbags")
    from agv_fleet_manager.bags import io

    return io


@pytest.fixture(scope="module")
def base_bags(bags_io, tmp_path_factory):
    """A small bag of each storage: route commands and clock messages."""
    T = bags_io.typestore().types
    Time = T["builtin_interfaces/msg/Time"]
    root = tmp_path_factory.mktemp("bags")
    for storage in bags_io.STORAGES:
        with bags_io.BagWriter(root / storage, storage) as w:
            for k in range(6):
                wp = [T["agv_fleet_msgs/msg/TimedWaypoint"](
                    stamp=Time(sec=k + j, nanosec=0),
                    position=T["geometry_msgs/msg/Point"](x=0.5 * j, y=1.0, z=0.0), cell=j)
                    for j in range(4)]
                w.write("/agv/agv01/route_command", "agv_fleet_msgs/msg/RouteCommand", k * 10**9,
                        T["agv_fleet_msgs/msg/RouteCommand"](
                            header=T["std_msgs/msg/Header"](stamp=Time(sec=k, nanosec=5),
                                                            frame_id="map"),
                            agv_id="agv01", plan_id=k, waypoints=wp,
                            valid_for=T["builtin_interfaces/msg/Duration"](sec=5, nanosec=0),
                            hold=bool(k % 2)))
                w.write("/clock", "rosgraph_msgs/msg/Clock", k * 10**9 + 1,
                        T["rosgraph_msgs/msg/Clock"](clock=Time(sec=k, nanosec=0)))
    return root


@st.composite
def _bag_mutation(draw):
    storage = draw(st.sampled_from(["mcap", "sqlite3"]))
    target = draw(st.sampled_from(["data", "data", "metadata"]))
    op = draw(st.sampled_from(["truncate", "flip", "garbage", "zero", "insert", "fields"]
                              if target == "metadata" else
                              ["truncate", "flip", "flip", "garbage", "zero", "insert"]))
    return storage, target, op, draw(st.randoms(use_true_random=False))


def _mutate(path: Path, op: str, rng) -> None:
    b = bytearray(path.read_bytes())
    if op == "truncate":
        b = b[:rng.randrange(len(b))]
    elif op == "flip":
        for _ in range(rng.randint(1, 8)):
            i = rng.randrange(len(b))
            b[i] ^= 1 << rng.randrange(8)
    elif op == "garbage":
        b = bytearray(rng.randbytes(rng.randrange(0, 3000)))
    elif op == "zero":
        i, n = rng.randrange(len(b)), rng.randint(1, 64)
        b[i:i + n] = bytes(len(b[i:i + n]))
    elif op == "insert":
        i = rng.randrange(len(b))
        b[i:i] = rng.randbytes(rng.randint(1, 50))
    else:  # a field of metadata.yaml deleted or given a value of another type
        doc = yaml.safe_load(bytes(b))
        paths = list(_all_paths(doc))[1:]
        p = paths[rng.randrange(len(paths))]
        parent = doc
        for k in p[:-1]:
            parent = parent[k]
        if rng.random() < 0.3:
            del parent[p[-1]]
        else:
            parent[p[-1]] = rng.choice([None, 0, -1, 2**70, "x", "", [], {}, [1], {"a": 1},
                                        1.5, True])
        b = bytearray(yaml.safe_dump(doc).encode())
    path.write_bytes(bytes(b))


@pytest.mark.bags
@settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(case=_bag_mutation())
@example(case=("mcap", "metadata", "fields", random.Random(3)))
def test_damaged_bags_read_as_valid_messages_or_a_bag_error(bags_io, base_bags, case):
    storage, target, op, rng = case
    types = bags_io.typestore().types
    with tempfile.TemporaryDirectory() as d:
        bag = Path(d) / "b"
        shutil.copytree(base_bags / storage, bag)
        f = bag / "metadata.yaml" if target == "metadata" else next(
            p for p in bag.iterdir() if p.name != "metadata.yaml")
        _mutate(f, op, rng)
        try:
            msgs = list(bags_io.read_bag(bag))
        except bags_io.BagError as exc:
            assert str(bag) in str(exc), exc
            return
        for m in msgs:  # what it yields is real data
            assert isinstance(m, bags_io.BagMessage) and isinstance(m.topic, str)
            assert m.msgtype in types and isinstance(m.timestamp_ns, int)
            assert type(m.data).__msgtype__ == m.msgtype


@functools.lru_cache(maxsize=1)
def _fleet_bag_messages():
    """The first 4 s of the shipped demo bag (meta, tasks, states, commands, status)."""
    from agv_fleet_manager.bags.io import read_bag

    return [m for m in read_bag(ROOT / "test/data/demo_normal") if m.timestamp_ns <= 4 * 10**9]


_json = st.recursive(
    st.one_of(st.none(), st.booleans(), st.integers(-2**64, 2**64), st.floats(-1e300, 1e300),
              st.text(max_size=6), st.sampled_from(["paper_plant", "paper", "", "/nope.yaml",
                                                    str(PAPER), "x" * 5000, "a\x00b"])),
    lambda inner: st.one_of(st.lists(inner, max_size=2),
                            st.dictionaries(st.text(max_size=3), inner, max_size=2)),
    max_leaves=4)


@st.composite
def _damaged_meta(draw):
    msgs = _fleet_bag_messages()
    meta = json.loads(next(m for m in msgs if m.topic == "/bag/meta").data.data)
    for _ in range(draw(st.integers(1, 2))):
        paths = list(_all_paths(meta))
        p = paths[draw(st.integers(0, len(paths) - 1))]
        if not p:
            meta = draw(_json)
            break
        parent = meta
        for k in p[:-1]:
            parent = parent[k]
        if draw(st.booleans()):
            del parent[p[-1]]
        else:
            parent[p[-1]] = draw(_json)
    text = json.dumps(meta)
    if draw(st.integers(0, 9)) == 0:
        text = text[:draw(st.integers(0, len(text)))]
    return text


@pytest.mark.bags
@settings(max_examples=10, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(text=_damaged_meta())
@example(text=json.dumps({"plant": "paper_plant"}))  # no plant_file: used to load '.'
def test_a_damaged_recording_meta_is_a_bag_error(bags_io, text):
    from agv_fleet_manager.bags.replay import recorded_planner

    T = bags_io.typestore().types
    with tempfile.TemporaryDirectory() as d:
        bag = Path(d) / "b"
        with bags_io.BagWriter(bag) as w:
            for m in _fleet_bag_messages():
                data = T["std_msgs/msg/String"](data=text) if m.topic == "/bag/meta" else m.data
                w.write(m.topic, m.msgtype, m.timestamp_ns, data)
        try:
            _, _, cfg, _ = recorded_planner(bag, None)
        except bags_io.BagError as exc:
            assert str(bag) in str(exc), exc
            return
        except PlantFileError as exc:  # the plant file it names exists but does not load
            assert exc.source and exc.where, exc
            return
        assert isinstance(cfg, PlannerNodeConfig)
