"""``RUN/.lock``: keeps two runs from writing one run folder at once.

A leaf module: it needs only the errors and :func:`stmcl.run.pid_alive`.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import logging
import os
import socket
import stat
import time

from .errors import RunError
from .run import pid_alive

log = logging.getLogger("stmcl")

LOCK_NAME = ".lock"


@contextlib.contextmanager
def _takeover_guard(folder):
    """An exclusive flock on the run folder itself (no extra file), held while a stale lock is checked and
    replaced, so two processes can never both take over the same stale lock. Where the file system has
    no flock, the takeover goes unguarded (and can race, as it did before)."""
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        yield
        return
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX)
        except OSError:
            pass
        yield
    finally:
        os.close(fd)  # closing releases the flock


class RunLock:
    """``RUN/.lock`` (JSON: pid, host, start time, command) held while a run writes RUN.

    Taken by a hard link of a complete temporary file (atomic, never half-written); a lock of a
    process that no longer exists on this host (or whose pid now belongs to a newer process) is
    stale and taken over with a warning, one process at a time (:func:`_takeover_guard`); a live one,
    or one from another host, makes the run refuse.
    """

    def __init__(self, run_path, command: str = ""):
        self.run = os.fspath(run_path)
        self.path = os.path.join(self.run, LOCK_NAME)
        self.command = command
        self._content: bytes | None = None

    def acquire(self) -> "RunLock":
        os.makedirs(self.run, exist_ok=True)
        now = time.time()
        info = {"pid": os.getpid(), "host": socket.gethostname(), "started": now,
                "started_at": time.strftime("%Y-%m-%dT%H:%M:%S%z", time.localtime(now)), "command": self.command}
        content = (json.dumps(info) + "\n").encode()
        tmp = f"{self.path}.{os.getpid()}.tmp"
        with open(tmp, "wb") as fh:
            fh.write(content)
        try:
            for _ in range(5):
                if self._try_link(tmp):
                    self._content = content
                    return self
                with _takeover_guard(self.run):  # one takeover at a time: a stale lock cannot be won twice
                    raw, other = self._read()
                    if raw == b"":  # released meanwhile: try again
                        continue
                    why = self._stale(other, raw is None)
                    if why is None:
                        raise RunError(self._held_message(other))
                    log.warning("%s: taking over a stale lock (%s)", self.path, why)
                    # under the guard the lock is still the stale one read above: its holder is gone, and
                    # a new lock can only be linked once it is unlinked
                    try:
                        os.unlink(self.path)
                    except FileNotFoundError:
                        pass
                    if self._try_link(tmp):
                        self._content = content
                        return self
            raise RunError(f"{self.path}: cannot take the run lock (another run keeps taking it)")
        finally:
            try:
                os.unlink(tmp)
            except FileNotFoundError:
                pass

    def _try_link(self, tmp: str) -> bool:
        try:
            os.link(tmp, self.path)
            return True
        except FileExistsError:
            return False
        except OSError:  # a file system without hard links: exclusive create instead
            try:
                fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
            except FileExistsError:
                return False
            with os.fdopen(fd, "wb") as fh, open(tmp, "rb") as src:
                fh.write(src.read())
            return True

    def _read(self):
        try:
            if not stat.S_ISREG(os.stat(self.path).st_mode):
                return None, None  # a FIFO or device here is never opened: unreadable, so never taken over
            with open(self.path, "rb") as fh:
                raw = fh.read()
        except FileNotFoundError:
            return b"", None
        except OSError:
            return None, None
        try:
            return raw, json.loads(raw)
        except (ValueError, UnicodeDecodeError):
            return raw, None

    def _stale(self, other, unreadable: bool) -> str | None:
        """Why the lock is stale, or None when its holder may be alive."""
        if other is None:
            if unreadable:
                return None
            try:
                age = time.time() - os.path.getmtime(self.path)
            except FileNotFoundError:
                return "it was just released"
            return f"unparseable, {age:.0f} s old" if age > 60 else None
        if not isinstance(other, dict) or other.get("host") != socket.gethostname():
            return None
        pid = other.get("pid")
        if not isinstance(pid, int):
            return "no pid in it"
        if not pid_alive(pid):
            return f"pid {pid} on {other.get('host')} is gone (started {other.get('started_at', '?')})"
        try:
            import psutil  # psutil: ~0.01 s to import, only to check a held lock's pid

            if psutil.Process(pid).create_time() > float(other.get("started", 0)) + 2:
                return f"pid {pid} now belongs to a newer process"
        except Exception:  # noqa: BLE001 - no psutil or no access: trust the pid
            pass
        return None

    def _held_message(self, other) -> str:
        if isinstance(other, dict):
            who = (f"pid {other.get('pid')} on {other.get('host')} since {other.get('started_at', '?')}"
                   f" ({other.get('command') or 'stmcl'})")
        else:
            who = "another run"
        return (f"{self.run} is in use by {who}: {self.path} is held. Wait for that run to end, or, if it "
                f"is certainly gone (e.g. it ran on another host), delete {self.path}")

    def release(self) -> None:
        if self._content is None:
            return
        raw, _ = self._read()
        if raw == self._content:
            try:
                os.unlink(self.path)
            except FileNotFoundError:
                pass
        self._content = None

    def __enter__(self):
        return self.acquire()

    def __exit__(self, *exc):
        self.release()
        return False


def stage_lock(run_path, command: str = ""):
    """RUN/.lock for a stage that writes into a finished run (graph, snap, view; synth writing inside RUN),
    held for the whole stage: two stages never write one run at once (a ``graph --force`` beside ``snap``
    lost the graph's result). A RUN that is not a folder gets none: its reader says what is wrong."""
    return RunLock(run_path, command) if os.path.isdir(run_path) else contextlib.nullcontext()

