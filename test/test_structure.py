"""The package's import structure: no import cycles between modules, and the layers of
README "How it works" (core at the bottom, ros and the command line on top).

Pure Python with :mod:`ast` (nothing is imported): every ``import`` and ``from ... import``
of every module under ``agv_fleet_manager/``, at module level and inside functions (lazy
imports are still dependencies), relative and absolute; also ``importlib.import_module``,
``__import__`` and :func:`~agv_fleet_manager.solvers.base.lazy_import` with a literal name,
and a string that is exactly one of our module names (the solver registry's entries).
"""

from __future__ import annotations

import ast
from dataclasses import dataclass
from pathlib import Path

import pytest

PACKAGE = "agv_fleet_manager"
ROOT = Path(__file__).resolve().parents[1] / PACKAGE

#: layer -> the layers it may import (its own included); ``cli`` (agv_fleet_manager/cli.py)
#: may import every layer. The root package (``__version__``) may be imported by all.
LAYERS: dict[str, frozenset[str]] = {
    "core": frozenset({"core"}),
    "solvers": frozenset({"core", "solvers"}),
    "control": frozenset({"core", "solvers", "control"}),
    "sim": frozenset({"core", "solvers", "control", "sim"}),
    "bags": frozenset({"core", "solvers", "control", "bags"}),
    # VDA 5050 (MQTT, JSON): the protocol, orders from plans, the mock VDA 5050 vehicle
    "vda5050": frozenset({"core", "solvers", "control", "vda5050"}),
    "ros": frozenset({"core", "solvers", "control", "sim", "bags", "vda5050", "ros"}),
    "cli": frozenset({"core", "solvers", "control", "sim", "bags", "vda5050", "ros", "cli"}),
}
#: the layers that may import ROS client libraries and message packages
ROS_LAYERS = frozenset({"ros"})
ROS_PACKAGES = frozenset({
    "rclpy", "rcl_interfaces", "builtin_interfaces", "rosidl_runtime_py", "rosbag2_py",
    "launch", "launch_ros", "ament_index_python", "message_filters", "tf2_ros",
})
ROS_SUFFIXES = ("_msgs", "_srvs", "_interfaces", "_actions")
_IMPORT_CALLS = frozenset({"import_module", "__import__", "lazy_import"})


@dataclass(frozen=True)
class Import:
    """One import in ``module`` (a dotted name) of ``target`` (a dotted name)."""

    module: str
    target: str
    file: str
    line: int
    lazy: bool  # inside a function or class body, not at module level
    how: str  # "import", "from", "call" or "string"

    def __str__(self) -> str:
        where = "in a function" if self.lazy else "module level"
        kind = {"call": "imports by name", "string": "names in a string"}.get(
            self.how, "imports")
        return f"{self.file}:{self.line} ({where}): {self.module} {kind} {self.target}"


def module_names(root: Path) -> dict[str, Path]:
    """Dotted module name -> file, for every ``.py`` file under ``root`` (a package)."""
    out = {}
    for f in sorted(root.rglob("*.py")):
        parts = [root.name, *f.relative_to(root).with_suffix("").parts]
        if parts[-1] == "__init__":
            parts.pop()
        out[".".join(parts)] = f
    return out


def _lazy_lines(tree: ast.Module) -> set[int]:
    """Line numbers of every statement inside a function or class body."""
    lines = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            for sub in ast.walk(node):
                if sub is not node and hasattr(sub, "lineno"):
                    lines.add(sub.lineno)
    return lines


def imports_of(module: str, path: Path, modules: dict[str, Path],
               rel_to: Path) -> list[Import]:
    """Every import in one module, targets as absolute dotted names (ours resolved to the
    module imported: ``from . import demo`` in ``ros.live_bags`` is ``ros.demo``)."""
    tree = ast.parse(path.read_text(), filename=str(path))
    lazy = _lazy_lines(tree)
    is_pkg = path.name == "__init__.py"
    package = module if is_pkg else module.rpartition(".")[0]
    file = str(path.relative_to(rel_to))
    out = []

    def add(target: str, node: ast.AST, how: str) -> None:
        out.append(Import(module, target, file, node.lineno, node.lineno in lazy, how))

    by_call = set()  # the names given to import calls, not counted again as strings
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                add(a.name, node, "import")
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - (node.level - 1)]
                if not base:
                    raise ValueError(f"{file}:{node.lineno}: relative import beyond the package")
                src = ".".join(base + ([node.module] if node.module else []))
            else:
                src = node.module
            subs = [f"{src}.{a.name}" for a in node.names if f"{src}.{a.name}" in modules]
            if subs:  # from a package import its submodules
                for s in subs:
                    add(s, node, "from")
            if len(subs) < len(node.names):  # names defined in src itself
                add(src, node, "from")
        elif isinstance(node, ast.Call) and node.args:
            f = node.func
            name = f.attr if isinstance(f, ast.Attribute) else getattr(f, "id", "")
            arg = node.args[0]
            if name in _IMPORT_CALLS and isinstance(arg, ast.Constant) \
                    and isinstance(arg.value, str):
                add(arg.value, node, "call")
                by_call.add(id(arg))
        elif isinstance(node, ast.Constant) and isinstance(node.value, str) \
                and node.value in modules and node.value != module and id(node) not in by_call:
            add(node.value, node, "string")
    return out


def ours(target: str, modules: dict[str, Path]) -> str | None:
    """The module of ours that ``target`` names (``pkg.mod.func`` -> ``pkg.mod``), if any."""
    parts = target.split(".")
    while parts:
        name = ".".join(parts)
        if name in modules:
            return name
        parts.pop()
    return None


def import_graph(root: Path) -> tuple[dict[str, Path], list[Import]]:
    """(our modules, every import in them) of the package at ``root``."""
    modules = module_names(root)
    found = []
    for m, f in modules.items():
        found += imports_of(m, f, modules, root.parent)
    return modules, found


def layer_of(module: str) -> str | None:
    """``core`` for ``agv_fleet_manager.core.plant``, ``cli`` for ``agv_fleet_manager.cli``;
    None for the root package."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else None


def is_ros_package(target: str) -> bool:
    top = target.split(".")[0]
    return top in ROS_PACKAGES or top.endswith(ROS_SUFFIXES)


def cycles(root: Path) -> list[str]:
    """One message per strongly connected component of more than one module (Tarjan's
    algorithm), listing the imports inside it."""
    modules, found = import_graph(root)
    edges: dict[str, dict[str, list[Import]]] = {m: {} for m in modules}
    for imp in found:
        t = ours(imp.target, modules)
        if t is not None and t != imp.module:
            edges[imp.module].setdefault(t, []).append(imp)
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    comps: list[list[str]] = []

    def visit(v: str) -> None:  # the package has tens of modules: recursion is fine
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(edges[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            comps.append(sorted(comp))

    for v in sorted(edges):
        if v not in index:
            visit(v)
    out = []
    for comp in sorted(c for c in comps if len(c) > 1):
        inside = [str(i) for i in sorted(
            (i for a in comp for b in edges[a] if b in comp for i in edges[a][b]),
            key=lambda i: (i.file, i.line))]
        out.append(f"import cycle between {', '.join(comp)}:\n    " + "\n    ".join(inside))
    return out


def layer_violations(root: Path) -> list[str]:
    """Every import of ours that goes up a layer, and every ROS import outside ROS_LAYERS."""
    modules, found = import_graph(root)
    out = []
    for m in modules:
        if layer_of(m) is not None and layer_of(m) not in LAYERS:
            out.append(f"{modules[m].relative_to(root.parent)}: module {m} is in no layer; "
                       f"add {layer_of(m)!r} to LAYERS in test_structure.py")
    for imp in found:
        mine = layer_of(imp.module)
        t = ours(imp.target, modules)
        if t is not None:
            theirs = layer_of(t)
            if mine is None and theirs is not None:
                out.append(f"{imp}: the root package may import nothing else of ours")
            elif mine in LAYERS and theirs is not None and theirs not in LAYERS[mine]:
                out.append(f"{imp}: {mine} may import only "
                           f"{', '.join(sorted(LAYERS[mine]))}")
        elif is_ros_package(imp.target) and mine not in ROS_LAYERS:
            out.append(f"{imp}: only {', '.join(sorted(ROS_LAYERS))} may import ROS packages")
    return out


def test_no_import_cycles():
    found = cycles(ROOT)
    assert not found, "\n".join(found)


def test_layers():
    found = layer_violations(ROOT)
    assert not found, "\n".join(found)


def test_the_graph_sees_what_it_must(tmp_path):
    """The checker itself: lazy, relative, ``from . import`` and by-name imports all count,
    so a cycle through them and an upward or ROS import are found (and named)."""
    pkg = tmp_path / PACKAGE
    files = {
        "__init__.py": "",
        "cli.py": "from .ros import node\n",
        "core/__init__.py": "from .a import A\n",
        "core/a.py": "A = 1\n\ndef f():\n    from ..solvers import b\n    return b\n",
        "solvers/__init__.py": "",
        "solvers/b.py": "from ..core import a\nimport importlib\n"
                        "M = importlib.import_module('agv_fleet_manager.sim.s')\n",
        "sim/__init__.py": "",
        "sim/s.py": "def g():\n    import rclpy\n    return rclpy\n",
        "ros/__init__.py": "",
        "ros/node.py": "import rclpy\nfrom std_msgs.msg import String\nfrom .. import cli\n",
    }
    for name, text in files.items():
        (pkg / name).parent.mkdir(parents=True, exist_ok=True)
        (pkg / name).write_text(text)
    found = cycles(pkg)
    assert len(found) == 2, found
    cyc = next(c for c in found if "core.a" in c)
    assert "agv_fleet_manager.core.a, agv_fleet_manager.solvers.b" in cyc
    assert "core/a.py:4 (in a function): agv_fleet_manager.core.a imports " \
        "agv_fleet_manager.solvers.b" in cyc
    assert "agv_fleet_manager.cli, agv_fleet_manager.ros.node" in next(
        c for c in found if "cli" in c)
    bad = "\n".join(layer_violations(pkg))
    assert "agv_fleet_manager.core.a imports agv_fleet_manager.solvers.b: core may import " \
        "only core" in bad
    assert "agv_fleet_manager.solvers.b imports by name agv_fleet_manager.sim.s: solvers " \
        "may import only core, solvers" in bad
    assert "sim/s.py:2 (in a function): agv_fleet_manager.sim.s imports rclpy: only ros " \
        "may import ROS packages" in bad
    assert "agv_fleet_manager.ros.node imports agv_fleet_manager.cli: ros may import" in bad
    assert "ros/node.py:1" not in bad and "std_msgs" not in bad  # ros may import ROS
    assert len(layer_violations(pkg)) == 4


@pytest.mark.parametrize("target,ros", [("rclpy.node", True), ("agv_fleet_msgs.msg", True),
                                        ("diagnostic_msgs.msg", True),
                                        ("rcl_interfaces.msg", True),
                                        ("builtin_interfaces.msg", True),
                                        ("rosbags.typesys", False), ("numpy", False)])
def test_ros_packages(target, ros):
    assert is_ros_package(target) == ros
