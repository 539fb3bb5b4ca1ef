"""Resolving a plant argument (``--plant``, ``plant_file``) to a file: a path to a plant YAML
file or a MovingAI ``.map``, or the name of a shipped plant (``paper`` → paper_plant.yaml).

No ROS here: :func:`agv_fleet_manager.ros.config.resolve_plant_file` adds the package's share
directory of a ROS install (the ament index) on top of :func:`find_plant`.
"""

from __future__ import annotations

import sys
from pathlib import Path

from .plant_model import PlantFileError


def _is(test, p: Path) -> bool:
    """``test(p)`` (``Path.is_file``, ``Path.is_dir``), false for names the system refuses
    (too long, a NUL byte) instead of raising."""
    try:
        return test(p)
    except (OSError, ValueError):
        return False


def find_plant(name: str) -> Path:
    """A plant file path, or the name of a shipped plant (``paper`` → paper_plant.yaml).

    Args:
        name: an existing path (YAML or MovingAI ``.map``), or a shipped plant's name, with
            or without ``_plant`` and ``.yaml`` (``paper``, ``paper_plant``,
            ``paper_plant.yaml``).

    Returns:
        ``name`` as a path when it exists, else the shipped plant file: from the source
        tree's ``config/plants``, else from ``<sys.prefix>/share/agv_fleet_manager/
        config/plants`` (a pip install).

    Raises:
        PlantFileError: empty, a folder, or neither an existing file nor a shipped plant
            name.
    """
    roots = [Path(__file__).resolve().parents[2] / "config/plants",
             Path(sys.prefix) / "share/agv_fleet_manager/config/plants"]

    def shipped() -> str:
        return ", ".join(sorted({f.stem.removesuffix("_plant") for root in roots
                                 if root.is_dir() for f in root.glob("*.yaml")}))

    if not isinstance(name, str) or not name.strip():
        raise PlantFileError(repr(name), "file", "no plant file given; give a path or a "
                             f"shipped plant name ({shipped()})")
    p = Path(name)
    if _is(Path.is_dir, p):
        raise PlantFileError(name, "file", "is a folder, not a plant file; give a plant "
                             "YAML file or a MovingAI .map in it")
    if _is(Path.exists, p):
        return p
    stem = name.removesuffix(".yaml")
    for root in roots:
        for f in (root / f"{stem}_plant.yaml", root / f"{stem}.yaml"):
            if _is(Path.is_file, f):
                return f
    raise PlantFileError(name, "file", "does not exist and is not a shipped plant name "
                         f"({shipped()})")
