"""Generated warehouse plants: :func:`warehouse_plant` lives in :mod:`.generators` now and
is importable from here too."""

from .generators import warehouse_plant

__all__ = ["warehouse_plant"]
