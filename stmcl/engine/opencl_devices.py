"""OpenCL devices and programs: which device the engine runs on, and the kernel sources it builds.

Device choice follows pyopencl: ``PYOPENCL_CTX`` (e.g. ``0:1``) when set, else ``--device``
(``P:D`` indices or a case-insensitive substring of the device or platform name), else the
first GPU of any platform, else the first CPU device (PoCL's ``pthread`` in tests and CI).
"""

from __future__ import annotations

import os
from importlib import resources

from .base import EngineError

try:  # the engine is optional: no OpenCL at all means the numpy engine
    import pyopencl as cl
except Exception as exc:  # pragma: no cover - depends on the machine
    cl = None
    _IMPORT_ERROR = exc
else:
    _IMPORT_ERROR = None

KERNEL_HEADER = "common.h"  # macros every kernel file uses (kernels/common.h)


def available() -> bool:
    if cl is None:
        return False
    try:
        return any(p.get_devices() for p in cl.get_platforms())
    except Exception:
        return False


def list_devices() -> list[dict]:
    """Every platform's devices with memory and compute units (``stmcl devices``)."""
    if cl is None:
        return []
    out = []
    for pi, platform in enumerate(cl.get_platforms()):
        for di, dev in enumerate(platform.get_devices()):
            out.append({"id": f"{pi}:{di}", "platform": platform.name.strip(), "device": dev.name.strip(),
                        "type": cl.device_type.to_string(dev.type), "compute_units": dev.max_compute_units,
                        "global_memory_mib": dev.global_mem_size >> 20,
                        "max_alloc_mib": dev.max_mem_alloc_size >> 20,
                        "fp64": bool(dev.double_fp_config) if hasattr(dev, "double_fp_config") else False,
                        "version": dev.version.strip()})
    return out


def select_device(choice: str | None = None):
    """An OpenCL device by pyopencl's rules; raise EngineError for an unknown name."""
    if cl is None:
        raise EngineError(f"pyopencl is not usable here ({_IMPORT_ERROR})")
    platforms = cl.get_platforms()
    devices = [(pi, di, d) for pi, p in enumerate(platforms) for di, d in enumerate(p.get_devices())]
    if not devices:
        raise EngineError("no OpenCL device found")
    if choice is None and os.environ.get("PYOPENCL_CTX"):
        ctx = cl.create_some_context(interactive=False)
        return ctx.devices[0]
    if choice:
        text = choice.strip()
        if ":" in text or text.isdigit():
            parts = text.split(":")
            try:
                pi = int(parts[0])
                di = int(parts[1]) if len(parts) > 1 and parts[1] else 0
                return platforms[pi].get_devices()[di]
            except (ValueError, IndexError):
                pass
        low = text.lower()
        for _, _, d in devices:
            if low in d.name.lower() or low in d.platform.name.lower():
                return d
        known = ", ".join(f"{pi}:{di} {d.name.strip()}" for pi, di, d in devices)
        raise EngineError(f"unknown OpenCL device {choice!r}; devices here: {known}")
    for _, _, d in devices:
        if d.type & cl.device_type.GPU:
            return d
    return devices[0][2]


def _read_kernel_file(name: str) -> str:
    return resources.files("stmcl.kernels").joinpath(name).read_text(encoding="utf-8")


def kernel_source(name: str) -> str:
    """The text the device compiles: common.h, then the .cl file (``#line`` keeps the compiler's line
    numbers those of the file). One string, so pyopencl's and PoCL's build caches key on all of it,
    and no include path (PoCL's cache, folders with spaces) is involved."""
    return f"{_read_kernel_file(KERNEL_HEADER)}#line 1\n{_read_kernel_file(name)}"


def build_program(ctx, file: str, defines: dict | None = None):
    opts = ["-cl-mad-enable"] + [f"-D{k}={v}" for k, v in (defines or {}).items()]
    return cl.Program(ctx, kernel_source(file)).build(options=opts)
