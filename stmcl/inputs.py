"""Opening an input file, in one place for every reader: only a regular file of a bounded size is read.

A FIFO given as ``--path`` or left as ``RUN/graph.json`` would block the reader forever, ``/dev/zero`` would be
read until the memory runs out, and a folder or a socket gives an error that names nothing. Every reader (BVH,
JSON, CSV, Parquet, tiles) asks :func:`checked_input` first; ``fail(reason)`` makes the reader's own error,
so each keeps its message style ("--hubs FILE: …", "FILE, line 0: …"). A leaf module: it imports nothing of
the project.
"""

from __future__ import annotations

import hashlib
import os
import stat

MAX_TEXT_BYTES = 1 << 30  # a JSON or CSV input (a whole library's graph.json is tens of MB)


def checked_input(path, fail, limit: int | None = MAX_TEXT_BYTES) -> int:
    """The size of ``path`` once it is known to be a regular file (links followed) of at most ``limit`` bytes;
    else the exception ``fail(reason)``, raised."""
    try:
        info = os.stat(path)
    except OSError as exc:
        raise fail(f"cannot read ({exc.strerror or exc})") from None
    if not stat.S_ISREG(info.st_mode):
        mode = info.st_mode
        kind = ("a FIFO" if stat.S_ISFIFO(mode) else "a device" if stat.S_ISCHR(mode) or stat.S_ISBLK(mode)
                else "a folder" if stat.S_ISDIR(mode) else "not a file")
        raise fail(f"{kind}, not a regular file; only regular files are read")
    if limit is not None and info.st_size > limit:
        raise fail(f"{_size(info.st_size)}; files over {_size(limit)} are refused")
    return info.st_size


def read_input_bytes(path, fail, limit: int = MAX_TEXT_BYTES) -> bytes:
    """The bytes of the regular file ``path`` (:func:`checked_input`), at most ``limit`` of them (one that grew
    past it while being read is refused too)."""
    checked_input(path, fail, limit)
    try:
        with open(path, "rb") as fh:
            data = fh.read(limit + 1)
    except OSError as exc:
        raise fail(f"cannot read ({exc.strerror or exc})") from None
    if len(data) > limit:
        raise fail(f"over {_size(limit)}; larger files are refused")
    return data


def read_input_text(path, fail, limit: int = MAX_TEXT_BYTES, encoding: str = "utf-8-sig") -> str:
    """:func:`read_input_bytes` decoded; ``fail("not UTF-8 text …")`` when it does not decode."""
    data = read_input_bytes(path, fail, limit)
    try:
        return data.decode(encoding)
    except UnicodeDecodeError as exc:
        line = data[:exc.start].count(b"\n") + 1
        raise fail(f"not UTF-8 text (line {line})") from None


def file_sha256(path) -> str:
    """The SHA-256 of a file's bytes (hex), read a MiB at a time: what the run records of the files it checks
    when a later stage reads them (corpus clips, snapped clips)."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _size(n: int) -> str:
    for unit, scale in (("GiB", 1 << 30), ("MiB", 1 << 20), ("KiB", 1 << 10)):
        if n >= scale:
            return f"{n / scale:.1f} {unit}"
    return f"{n} bytes"


__all__ = ["MAX_TEXT_BYTES", "checked_input", "file_sha256", "read_input_bytes", "read_input_text"]
