"""OpenCL devices and programs: which device the engine runs on, the kernel sources it builds, and which
devices can build them.

Device choice follows pyopencl: ``PYOPENCL_CTX`` (e.g. ``0:1``) when set, else ``--device`` (``P:D``
indices or a case-insensitive substring of the device or platform name), else the default: the first
device, GPUs before the others, whose compiler builds stmcl's kernels. A device can be listed and still
not build anything: the PoCL that PyPI ships (3.0, LLVM 14) refuses CPUs newer than its LLVM ("unknown
target CPU 'generic'"), while Debian's PoCL builds on the same machine. A build that fails raises
:class:`DeviceBuildError` (a user error, exit 2) with the compiler's reason, and the verdict is kept in
a small cache file (``verdicts_file``: ``cached_failure``, ``record_verdict``) so the default choice skips
that device without trying again.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import json
import logging
import os
import re
import sys
import tempfile
import threading
import time
from importlib import resources

from ..run import atomic_write_json
from .base import EngineError

_IMPORT_ERROR: Exception | None
try:  # the engine is optional: no OpenCL at all means the numpy engine
    import pyopencl as cl
except Exception as exc:  # pragma: no cover - depends on the machine
    cl = None  # type: ignore[assignment]  # no pyopencl: what available() and select_device() test
    _IMPORT_ERROR = exc
else:
    _IMPORT_ERROR = None

log = logging.getLogger(__name__)

KERNEL_HEADER = "common.h"  # macros every kernel file uses (kernels/common.h)

HOW_TO_GET_OPENCL = ("to run the OpenCL kernels here, install a PoCL whose LLVM knows this CPU: on Debian or Ubuntu "
                     "`apt-get install pocl-opencl-icd` (PyPI's PoCL 3.0 cannot build for CPUs newer than its "
                     "LLVM 14), or a GPU's OpenCL driver; `stmcl devices` shows what builds")


class DeviceBuildError(EngineError):
    """An OpenCL device whose compiler cannot build stmcl's kernels (not a bug of ours: exit 2)."""

    def __init__(self, device_label: str, reason: str, cached: bool = False):
        self.device_label, self.reason, self.cached = device_label, reason, cached
        super().__init__(f"OpenCL device {device_label} cannot build stmcl's kernels: {reason}")


def available() -> bool:
    if cl is None:
        return False
    try:
        return any(p.get_devices() for p in cl.get_platforms())
    except Exception:
        return False


def all_devices() -> list[tuple[str, cl.Device]]:
    """("P:D", device) for every device of every platform, in the ICD loader's order."""
    if cl is None:
        return []
    try:
        platforms = cl.get_platforms()
    except cl.Error:  # no ICD at all (PLATFORM_NOT_FOUND_KHR)
        return []
    return [(f"{pi}:{di}", d) for pi, p in enumerate(platforms) for di, d in enumerate(p.get_devices())]


def device_id(device) -> str:
    """The "P:D" of a device (as --device and PYOPENCL_CTX take it)."""
    return next((i for i, d in all_devices() if d == device), "?:?")


def platform_release(platform) -> str:
    """The platform's release in short ("PoCL 3.1+debian, LLVM 15.0.6"): two PoCLs on one machine share
    the platform name and tell apart only by this."""
    text = platform.version.strip()
    parts = re.findall(r"PoCL \S+|LLVM \S+", text)
    return ", ".join(p.rstrip(",") for p in parts) or text


def device_label(device) -> str:
    return f"{device_id(device)} {device.name.strip()} ({platform_release(device.platform)})"


def default_order() -> list[tuple[str, cl.Device]]:
    """The devices the default choice tries, in order: GPUs first, then the rest (each in loader order)."""
    devices = all_devices()
    return ([x for x in devices if x[1].type & cl.device_type.GPU]
            + [x for x in devices if not x[1].type & cl.device_type.GPU])


def list_devices() -> list[dict]:
    """Every platform's devices with memory and compute units (``stmcl devices``)."""
    out = []
    for ident, dev in all_devices():
        out.append({"id": ident, "platform": dev.platform.name.strip(), "device": dev.name.strip(),
                    "platform_version": dev.platform.version.strip(), "release": platform_release(dev.platform),
                    # pyopencl's stub makes device_type.to_string (a classmethod) an enum member
                    "type": cl.device_type.to_string(dev.type),  # type: ignore[operator]
                    "compute_units": dev.max_compute_units,
                    "global_memory_mib": dev.global_mem_size >> 20,
                    "max_alloc_mib": dev.max_mem_alloc_size >> 20,
                    "fp64": bool(dev.double_fp_config) if hasattr(dev, "double_fp_config") else False,
                    "version": dev.version.strip()})
    return out


def select_device(choice=None):
    """The device named by PYOPENCL_CTX or ``choice`` (a device, "P:D" or a name substring), or, with
    neither, the first of :func:`default_order` (whether it builds is the engine's question); EngineError
    for an unknown name."""
    if cl is None:
        raise EngineError(f"pyopencl is not usable here ({_IMPORT_ERROR})")
    if isinstance(choice, cl.Device):
        return choice
    devices = all_devices()
    if not devices:
        raise EngineError("no OpenCL device found")
    if choice is None and os.environ.get("PYOPENCL_CTX"):
        try:
            return cl.create_some_context(interactive=False).devices[0]
        except Exception as exc:
            raise EngineError(f"PYOPENCL_CTX={os.environ['PYOPENCL_CTX']!r} names no usable device ({exc}); "
                              f"devices here: {_known(devices)}") from None
    if choice:
        text = choice.strip()
        if ":" in text or text.isdigit():
            parts = text.split(":")
            try:
                pi = int(parts[0])
                di = int(parts[1]) if len(parts) > 1 and parts[1] else 0
                return cl.get_platforms()[pi].get_devices()[di]
            except (ValueError, IndexError):
                pass
        low = text.lower()
        for _, d in devices:
            if low in d.name.lower() or low in d.platform.name.lower():
                return d
        raise EngineError(f"unknown OpenCL device {choice!r}; devices here: {_known(devices)}")
    return default_order()[0][1]


def _known(devices) -> str:
    return ", ".join(f"{i} {d.name.strip()}" for i, d in devices)


def _read_kernel_file(name: str) -> str:
    return resources.files("stmcl.kernels").joinpath(name).read_text(encoding="utf-8")


def kernel_source(name: str) -> str:
    """The text the device compiles: common.h, then the .cl file (``#line`` keeps the compiler's line
    numbers those of the file). One string, so pyopencl's and PoCL's build caches key on all of it,
    and no include path (PoCL's cache, folders with spaces) is involved."""
    return f"{_read_kernel_file(KERNEL_HEADER)}#line 1\n{_read_kernel_file(name)}"


def compiler_reason(message: str) -> str:
    """The compiler's own words from a failed build's message (its first error lines), not pyopencl's
    wrapping ("clBuildProgram failed: BUILD_PROGRAM_FAILURE - …" three times, the device's address)."""
    lines = [line.strip() for line in message.splitlines() if line.strip()]
    errors = [line for line in lines if re.search(r"\berror\b", line, re.IGNORECASE)
              and "clBuildProgram failed" not in line]
    text = "; ".join(dict.fromkeys(errors[:3])) if errors else (lines[0] if lines else "")
    return (text or "the build failed and the compiler said nothing")[:300]


def build_program(ctx, file: str, defines: dict | None = None):
    """``file``'s program built for ctx's device; DeviceBuildError (the compiler's reason) if it fails."""
    opts = ["-cl-mad-enable"] + [f"-D{k}={v}" for k, v in (defines or {}).items()]
    try:
        with _compiler_output_to_debug():
            return cl.Program(ctx, kernel_source(file)).build(options=opts)
    except cl.Error as exc:
        device = ctx.devices[0]
        raise DeviceBuildError(device_label(device), f"{file}: {compiler_reason(str(exc))}") from None


_BUILD_LOCK = threading.Lock()


@contextlib.contextmanager
def _compiler_output_to_debug():
    """PoCL's clang writes its diagnostics straight to file descriptor 2 as well as into the build log
    ("1 error generated.", or a list of every CPU name it knows): hold them while building and pass them
    to the debug log (-vv), so a failed build reaches the user once, as stmcl's own message."""
    with _BUILD_LOCK, tempfile.TemporaryFile() as held:
        try:
            sys.stderr.flush()
            saved = os.dup(2)
        except (OSError, ValueError, AttributeError):  # no fd 2 (or no sys.stderr): build as it is
            yield
            return
        os.dup2(held.fileno(), 2)
        try:
            yield
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            held.seek(0)
            text = held.read().decode("utf-8", "replace").strip()
            if text:
                log.debug("OpenCL compiler output: %s", text)


# --- the verdict cache: which devices cannot build the kernels ---------------------------------------

def cache_folder() -> str:
    """``STMCL_CACHE_DIR``, else ``$XDG_CACHE_HOME/stmcl``, else ``~/.cache/stmcl``."""
    if os.environ.get("STMCL_CACHE_DIR"):
        return os.environ["STMCL_CACHE_DIR"]
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "stmcl")


def verdicts_file() -> str:
    return os.path.join(cache_folder(), "opencl-builds.json")


def verdict_key(device) -> str:
    """What a verdict holds for: this device under this driver and platform version, this pyopencl, these
    kernel sources (an upgraded PoCL or changed kernels are tried again)."""
    parts = (device.platform.name, device.platform.version, device.name, device.version, device.driver_version,
             cl.VERSION_TEXT, _sources_digest())
    return hashlib.sha256("\0".join(parts).encode("utf-8")).hexdigest()


@functools.lru_cache(maxsize=1)
def _sources_digest() -> str:
    """sha256 of every kernel file (.cl, .h) in name order."""
    files = sorted(p.name for p in resources.files("stmcl.kernels").iterdir() if p.name.endswith((".cl", ".h")))
    return hashlib.sha256("\0".join(_read_kernel_file(name) for name in files).encode("utf-8")).hexdigest()


def _read_verdicts() -> dict:
    try:
        with open(verdicts_file(), encoding="utf-8") as fh:
            data = json.load(fh)
        return data if isinstance(data, dict) else {}
    except (OSError, ValueError):
        return {}  # none yet, unreadable or damaged: every device is tried


def cached_failure(device) -> str | None:
    """The compiler's reason if this device was found not to build these kernels, else None."""
    entry = _read_verdicts().get(verdict_key(device))
    if isinstance(entry, dict) and entry.get("builds") is False:
        return str(entry.get("reason") or "the build failed")
    return None


def record_verdict(device, builds: bool, reason: str | None = None) -> None:
    """Keep (or clear) this device's verdict; a cache that cannot be written is only a debug line."""
    verdicts = _read_verdicts()
    key = verdict_key(device)
    if builds:
        if key not in verdicts:
            return  # only failures are kept: a device that builds is simply used
        del verdicts[key]
    else:
        verdicts[key] = {"device": device_label(device), "builds": False, "reason": reason,
                         "checked": time.strftime("%Y-%m-%dT%H:%M:%S")}
    try:
        os.makedirs(cache_folder(), exist_ok=True)
        atomic_write_json(verdicts_file(), verdicts)
    except OSError as exc:
        log.debug("could not write the OpenCL build cache %s: %s", verdicts_file(), exc)
