"""Which antnav loops run on this laptop, and where they listen: one small file per robot id.

A loop (``antnav run``, ``antnav demo``, ``antnav replay --publish``) listens on Zenoh's usual port 7447
when it is free and on any free loopback port otherwise, so `antnav view` cannot guess the port. Each
loop therefore writes ``$XDG_RUNTIME_DIR/antnav/<robot-id>.json`` (``/tmp/antnav-<uid>/`` without
XDG_RUNTIME_DIR; the folder is private to the user) with its endpoints, pid and command, and holds an
exclusive ``flock`` on it for as long as it runs. The lock is what makes an entry live: the kernel drops it
when the process dies, however it dies, so a file left by ``kill -9`` is recognised as stale without
trusting a pid that may have been reused. The same lock refuses a second loop with the same robot id on
this laptop at once; :func:`antnav.transport.zenoh_bus.check_robot_id_free` asks Zenoh for the same id further
away (a router, another laptop).
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import stat
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any

SUBDIR = "antnav"


class DuplicateRobot(RuntimeError):
    """Another loop runs with this robot id; the message names it and the fix."""


class DiscoveryError(RuntimeError):
    """The runtime folder cannot be used safely; the message says why and what to do."""


def runtime_dir() -> Path:
    """``$XDG_RUNTIME_DIR/antnav``, or ``<tmp>/antnav-<uid>`` when the variable is not set."""
    base = os.environ.get("XDG_RUNTIME_DIR")
    if base:
        return Path(base) / SUBDIR
    return Path(tempfile.gettempdir()) / f"{SUBDIR}-{os.getuid()}"


def _private_dir() -> Path:
    """The runtime folder, created private (0700) and refused when another user could write into it."""
    folder = runtime_dir()
    try:
        folder.mkdir(mode=0o700, parents=True, exist_ok=True)
        info = folder.stat()
    except OSError as exc:
        raise DiscoveryError(f"cannot use the runtime folder {str(folder)!r}: {exc.strerror or exc}") from None
    if info.st_uid != os.getuid() or stat.S_IMODE(info.st_mode) & 0o022:
        raise DiscoveryError(
            f"the runtime folder {str(folder)!r} belongs to another user or is writable by others: remove it "
            "or set XDG_RUNTIME_DIR to a folder of your own"
        )
    return folder


@dataclass(frozen=True)
class LoopEntry:
    """A running loop as its file describes it."""

    robot_id: str
    endpoints: tuple[str, ...]
    pid: int
    command: str
    started: float  # time.time() when it registered

    def describe(self) -> str:
        return f"{self.robot_id!r} ({self.command}, pid {self.pid})"


class Registration:
    """This process's entry: the locked file, rewritten when the endpoints are known, removed on close."""

    def __init__(self, robot_id: str, command: str) -> None:
        self.robot_id = robot_id
        self.command = command
        self.path = _private_dir() / f"{robot_id}.json"
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o600)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = _read_entry(fd)
            os.close(fd)
            who = holder.describe() if holder is not None else f"{robot_id!r}"
            raise DuplicateRobot(
                f"robot id {robot_id!r} is already in use by the loop {who} on this laptop: stop it first or "
                "choose another --robot-id"
            ) from None
        except BaseException:
            os.close(fd)
            raise
        self._fd: int | None = fd
        self._started = time.time()
        self.publish(())

    def publish(self, endpoints: tuple[str, ...] | list[str]) -> None:
        """Write (again) what a viewer needs to find this loop."""
        assert self._fd is not None
        entry = {
            "robot_id": self.robot_id,
            "endpoints": list(endpoints),
            "pid": os.getpid(),
            "command": self.command,
            "started": self._started,
        }
        data = json.dumps(entry).encode()
        os.ftruncate(self._fd, 0)
        os.pwrite(self._fd, data, 0)

    def close(self) -> None:
        """Remove the entry (idempotent); the lock goes with the descriptor."""
        if self._fd is None:
            return
        with contextlib.suppress(OSError):
            os.unlink(self.path)
        os.close(self._fd)
        self._fd = None

    def __enter__(self) -> Registration:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()


def _read_entry(fd: int) -> LoopEntry | None:
    try:
        doc: Any = json.loads(os.pread(fd, 1 << 16, 0) or b"null")
        return LoopEntry(
            robot_id=str(doc["robot_id"]),
            endpoints=tuple(str(e) for e in doc["endpoints"]),
            pid=int(doc["pid"]),
            command=str(doc["command"]),
            started=float(doc["started"]),
        )
    except (OSError, ValueError, TypeError, KeyError):  # being written, or not ours
        return None


def running_loops() -> list[LoopEntry]:
    """The loops that run now (their file is locked), oldest first; stale files are skipped."""
    folder = runtime_dir()
    entries = []
    for path in sorted(folder.glob("*.json")) if folder.is_dir() else []:
        try:
            fd = os.open(path, os.O_RDONLY)
        except OSError:
            continue
        try:
            try:
                fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
            except BlockingIOError:  # held: a live loop
                entry = _read_entry(fd)
                if entry is not None:
                    entries.append(entry)
            else:  # nobody holds it: left behind by a loop that died
                fcntl.flock(fd, fcntl.LOCK_UN)
        finally:
            os.close(fd)
    return sorted(entries, key=lambda e: e.started)
