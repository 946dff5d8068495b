"""Distance engines behind one interface (``base.Engine``): OpenCL, and numpy as baseline/fallback."""

from __future__ import annotations

import logging

from .base import Engine, EngineError, Tile, tile_grid
from .numpy_engine import NumpyEngine

log = logging.getLogger(__name__)
ENGINES = ("auto", "opencl", "numpy")


def get_engine(name: str = "auto", device: str | None = None, **kw) -> Engine:
    """'auto': OpenCL when a platform exists, else numpy with a warning. pyopencl is imported only for
    OpenCL (a numpy run, a Dask worker's or a bench child's, does without it)."""
    if name not in ENGINES:
        raise EngineError(f"engine must be one of {', '.join(ENGINES)}, not {name!r}")
    if name == "numpy":
        return NumpyEngine(**kw)
    from .opencl_devices import available

    if name == "auto" and not available():
        if device:
            raise EngineError(f"--device {device!r} given but no OpenCL platform is available")
        log.warning("no OpenCL platform found: using the numpy engine (the same distances within float32 rounding, slower)")
        return NumpyEngine(**kw)
    from .opencl import OpenCLEngine

    return OpenCLEngine(device=device, **kw)


__all__ = ["Engine", "EngineError", "NumpyEngine", "Tile", "get_engine", "tile_grid"]
