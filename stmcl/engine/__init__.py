"""Distance engines behind one interface (``base.Engine``): OpenCL, and numpy as baseline/fallback."""

from __future__ import annotations

import logging
import os

from .base import Engine, EngineError, Tile, tile_grid
from .numpy_engine import NumpyEngine

log = logging.getLogger(__name__)
ENGINES = ("auto", "opencl", "numpy")


def get_engine(name: str = "auto", device: str | None = None, **kw) -> Engine:
    """'auto': OpenCL on the first device whose compiler builds the kernels (GPUs first), else numpy
    with a warning that says why and how to get OpenCL working; 'opencl': the same device choice, an
    EngineError where none builds. A device named by ``device`` or PYOPENCL_CTX is that device or an
    EngineError (DeviceBuildError when it cannot build). pyopencl is imported only for OpenCL (a numpy
    run, a Dask worker's or a bench child's, does without it)."""
    if name not in ENGINES:
        raise EngineError(f"engine must be one of {', '.join(ENGINES)}, not {name!r}")
    if name == "numpy":
        return NumpyEngine(**kw)
    from .opencl_devices import HOW_TO_GET_OPENCL, available  # pyopencl: ~0.06 s to import, OpenCL only

    if name == "auto" and not available():
        if device:
            raise EngineError(f"--device {device!r} given but no OpenCL platform is available")
        log.warning("no OpenCL platform found: using the numpy engine (the same distances within float32 rounding, "
                    "slower); %s", HOW_TO_GET_OPENCL)
        return NumpyEngine(**kw)
    from .opencl import OpenCLEngine, first_building_engine  # pyopencl: ~0.06 s to import, OpenCL only

    if device or os.environ.get("PYOPENCL_CTX"):
        return OpenCLEngine(device=device, **kw)
    engine, failures = first_building_engine(**kw)
    for failure in failures:  # told once, when first found; later runs skip the device quietly (-v tells)
        (log.info if failure.cached else log.warning)(
            "skipping %s%s", failure, " (found earlier; `stmcl devices` tries again)" if failure.cached else "")
    if engine is not None:
        return engine
    reasons = "; ".join(dict.fromkeys(f"{f.device_label}: {f.reason}" for f in failures)) or "no OpenCL device found"
    if name == "opencl":
        raise EngineError(f"no OpenCL device here can build stmcl's kernels ({reasons}); {HOW_TO_GET_OPENCL}")
    log.warning("no OpenCL device here can build stmcl's kernels (%s): using the numpy engine (the same distances "
                "within float32 rounding, slower); %s", reasons, HOW_TO_GET_OPENCL)
    return NumpyEngine(**kw)


__all__ = ["Engine", "EngineError", "NumpyEngine", "Tile", "get_engine", "tile_grid"]
