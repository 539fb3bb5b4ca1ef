"""Shared node plumbing: parameters from :class:`ParamSpec` tables, and the Jazzy entry-point
idiom (init, spin, shutdown on Ctrl-C or external shutdown)."""

from __future__ import annotations

import gc
import math
import sys
import time
from collections.abc import Callable, Sequence

import rclpy
from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    ParameterType,
)
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException
from rclpy.parameter import Parameter

from ..core.plant import PlantFileError
from .config import ParamSpec

_TYPES = {"float": ParameterType.PARAMETER_DOUBLE, "int": ParameterType.PARAMETER_INTEGER,
          "bool": ParameterType.PARAMETER_BOOL, "str": ParameterType.PARAMETER_STRING,
          "str_list": ParameterType.PARAMETER_STRING_ARRAY}


def descriptor(spec: ParamSpec) -> ParameterDescriptor:
    d = ParameterDescriptor(name=spec.name, type=_TYPES[spec.kind],
                            description=spec.description, read_only=spec.read_only)
    if spec.range is not None and spec.kind == "float":
        d.floating_point_range = [FloatingPointRange(from_value=float(spec.range[0]),
                                                     to_value=float(spec.range[1]), step=0.0)]
    elif spec.range is not None and spec.kind == "int":
        d.integer_range = [IntegerRange(from_value=int(spec.range[0]),
                                        to_value=int(spec.range[1]), step=1)]
    return d


def declare(node, specs: Sequence[ParamSpec]) -> dict:
    """Declare every parameter of ``specs`` on ``node``; returns their values."""
    for s in specs:
        if s.kind == "str_list" and not s.default:
            # An empty list has no type of its own: declare the type, without a value.
            node.declare_parameter(s.name, Parameter.Type.STRING_ARRAY, descriptor(s))
        else:
            node.declare_parameter(s.name, s.default, descriptor(s))
    return values(node, specs)


def values(node, specs: Sequence[ParamSpec]) -> dict:
    out = {}
    for s in specs:
        p = node.get_parameter_or(s.name, None)
        v = None if p is None else p.value
        out[s.name] = list(v) if s.kind == "str_list" and v is not None else v
    return out


def _shut_down_soon(context, grace_s: float = 1.0) -> bool:
    end = time.monotonic() + grace_s
    while context.ok() and time.monotonic() < end:
        time.sleep(0.05)  # only on the way out of a failed spin, bounded
    return not context.ok()


def run(make_node: Callable[[], object], args=None, spin=None) -> int:
    """``rclpy.init``, build the node, spin until Ctrl-C or shutdown, clean up.

    A configuration error while building the node (bad parameter, plant file) is printed
    with its fix and gives exit status 2."""
    rclpy.init(args=args)
    node = None
    try:
        node = make_node()
        # Everything imported and built so far lives as long as the process: keep the cyclic
        # GC from rescanning it on every collection (cuts the per-message cost).
        gc.collect()
        gc.freeze()
        try:
            (spin or rclpy.spin)(node)
        except (KeyboardInterrupt, ExternalShutdownException):
            pass
        except RuntimeError:
            # A Ctrl-C that lands inside rclpy's message conversion comes out as a
            # RuntimeError, a moment before rclpy's signal thread shuts the context down:
            # that is the shutdown, not an error. Still up after a grace period: re-raise.
            if not _shut_down_soon(node.context):
                raise
    except KeyboardInterrupt:  # Ctrl-C while starting up
        return 130
    except (ValueError, TypeError, PlantFileError, ParameterException) as exc:
        if node is not None:
            raise
        print(f"error: {exc}", file=sys.stderr)
        return 2
    finally:
        if node is not None:
            close = getattr(node, "close", None)
            if close is not None:
                close()
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


def json_clean(v):
    """``v`` for a JSON line: NaN and infinities as null (JSON has neither), recursively."""
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, dict):
        return {k: json_clean(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [json_clean(x) for x in v]
    return v
