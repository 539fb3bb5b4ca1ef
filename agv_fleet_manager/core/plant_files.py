"""Resolving a plant argument (``--plant``, ``plant_file``) to a file: a path to a plant YAML
file or a MovingAI ``.map``, or the name of a shipped plant (``paper`` → paper_plant.yaml).

No ROS here: :func:`agv_fleet_manager.ros.config.resolve_plant_file` adds the package's share
directory of a ROS install (the ament index) on top of :func:`find_plant`.
"""

from __future__ import annotations

import sys
from pathlib import Path

from .plant_model import PlantFileError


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
        PlantFileError: neither an existing file nor a shipped plant name.
    """
    p = Path(name)
    if p.exists():
        return p
    stem = name.removesuffix(".yaml")
    roots = [Path(__file__).resolve().parents[2] / "config/plants",
             Path(sys.prefix) / "share/agv_fleet_manager/config/plants"]
    for root in roots:
        for f in (root / f"{stem}_plant.yaml", root / f"{stem}.yaml"):
            if f.exists():
                return f
    shipped = sorted({f.stem.removesuffix("_plant") for root in roots if root.is_dir()
                      for f in root.glob("*.yaml")})
    raise PlantFileError(name, "file", "does not exist and is not a shipped plant name "
                         f"({', '.join(shipped)})")
