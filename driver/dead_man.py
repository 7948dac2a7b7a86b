"""The dead man: a watcher process that stops the wheels when the process driving the robot dies or freezes.

A Create 2 in Full mode keeps its last wheel velocities until told otherwise, so a driver process that
dies without a word (SIGKILL, the OOM killer, a segfault in a native library, a Python fatal error) would
leave the robot driving; no handler of that process can run. :class:`DeadMan` therefore starts a small
watcher process that holds a duplicate of the serial port's file descriptor and one end of a Unix socket
pair; the driver keeps the other end:

- the driver's process dies, however it dies: the kernel closes its end of the socket, the watcher's
  ``select`` returns end-of-file at once and it writes the stop (resync bytes, Drive Direct 0 0, pause the
  Start = Passive; bytes the driver built with the codec) on its copy of the port, drains it and
  exits. Measured: the mock's wheels stood still a few milliseconds after ``kill -9`` (see the README).
- the watcher dies: the driver's monitor thread sees end-of-file and calls ``on_death`` (the Create 2
  driver stops the wheels there and ends the run with a SafetyStop, so its close leaves Passive).
- the driver's process freezes (SIGSTOP, Ctrl-Z, a native deadlock holding the GIL): its serial reader
  thread stops sending the heartbeat it sends every :data:`HEARTBEAT_PERIOD`; after ``freeze_timeout``
  the watcher sends the same stop and stays. A driver that wakes up finds the robot in Passive, and its
  mode check ends the run.

The watcher runs in a session of its own, so a terminal hangup or Ctrl-C that reaches the loop's process
group does not take both down at once. It is this very file run as a script by the same interpreter in
isolated mode (``-I -S``): it imports only the standard library, so it starts in milliseconds and cannot
fail on an antnav import. Nothing here runs on the loop's 20 Hz tick: the heartbeat is a non-blocking
one-byte send from the serial reader thread.

The protocol over the socket (SOCK_STREAM, one byte per message): driver -> watcher ``B`` heartbeat,
``P`` + a file descriptor (SCM_RIGHTS) "use this port now" (after a reconnect), ``F`` "forget the port"
(it was closed: the watcher must not hold its exclusive lock), ``D`` "disarmed: the driver closed the
robot itself, exit quietly"; watcher -> driver ``R`` ready, ``K`` done (for P, F and D).
"""

from __future__ import annotations

import contextlib
import os
import select
import signal
import socket
import subprocess
import sys
import termios
import threading
import time
from collections.abc import Callable

#: The reader thread sends a heartbeat at most this often (wall seconds).
HEARTBEAT_PERIOD = 0.1
#: Without a heartbeat for this long (wall seconds) the watcher stops the robot: the driver is frozen. The
#: serial reader beats every 10 ms (every 0.5 s while it waits to reopen a lost port), so only a frozen
#: or starved process misses a whole second.
FREEZE_TIMEOUT = 1.0
#: How long the driver waits for the watcher to start and to acknowledge a command.
START_TIMEOUT = 10.0
ACK_TIMEOUT = 2.0

BEAT, PORT, FORGET, DISARM, READY, DONE = b"B", b"P", b"F", b"D", b"R", b"K"


class DeadManError(RuntimeError):
    """The watcher could not be started or stopped answering."""


class DeadMan:
    """The driver's side: starts the watcher for ``port_fd`` and keeps it informed; see the module text."""

    def __init__(
        self,
        port_fd: int,
        stop_bytes: bytes,
        on_death: Callable[[], None],
        *,
        freeze_timeout: float = FREEZE_TIMEOUT,
    ) -> None:
        self.on_death = on_death
        self._sock, child_end = socket.socketpair(socket.AF_UNIX, socket.SOCK_STREAM)
        port_copy = os.dup(port_fd)
        try:
            self.process = subprocess.Popen(
                [
                    sys.executable,
                    "-I",
                    "-S",
                    __file__,
                    str(child_end.fileno()),
                    str(port_copy),
                    stop_bytes.hex(),
                    repr(float(freeze_timeout)),
                ],
                pass_fds=(child_end.fileno(), port_copy),
                stdin=subprocess.DEVNULL,
                start_new_session=True,  # a terminal's SIGHUP/SIGINT to the loop's group does not reach it
            )
        except OSError as exc:
            self._sock.close()
            raise DeadManError(f"cannot start the dead man process: {exc}") from exc
        finally:
            child_end.close()
            os.close(port_copy)
        self.pid = self.process.pid
        self._ack = threading.Condition()
        self._acks = 0
        self._command_lock = threading.Lock()
        self._disarmed = False
        self._last_beat = 0.0
        self._ready = threading.Event()
        self._monitor = threading.Thread(target=self._watch, name="antnav-dead-man-monitor", daemon=True)
        self._monitor.start()
        if not self._ready.wait(START_TIMEOUT):
            self.disarm()
            raise DeadManError(f"the dead man process (pid {self.pid}) did not start within {START_TIMEOUT:g} s")

    @property
    def alive(self) -> bool:
        return self._monitor.is_alive()

    def beat(self) -> None:
        """Heartbeat (from the serial reader thread, as often as it likes: sent every HEARTBEAT_PERIOD)."""
        now = time.monotonic()
        if now - self._last_beat < HEARTBEAT_PERIOD:
            return
        self._last_beat = now
        with contextlib.suppress(OSError):  # full (a stopped watcher) or gone (the monitor reports that)
            self._sock.send(BEAT, socket.MSG_DONTWAIT)

    def use_port(self, port_fd: int) -> None:
        """The port was reopened: the watcher stops the wheels on this descriptor from now on."""
        self._command(PORT, [port_fd])

    def forget_port(self) -> None:
        """The port was closed: the watcher drops its copy (which would keep the port's exclusive lock)."""
        self._command(FORGET)

    def disarm(self) -> None:
        """The driver stopped the robot and releases it: the watcher exits without writing (idempotent)."""
        if self._disarmed:
            return
        self._disarmed = True
        with contextlib.suppress(DeadManError):
            self._command(DISARM)
        try:
            self.process.wait(ACK_TIMEOUT)
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait()
        self._sock.close()
        self._monitor.join(ACK_TIMEOUT)

    def _command(self, code: bytes, fds: list[int] | None = None) -> None:
        with self._command_lock, self._ack:
            expected = self._acks + 1
            try:
                if fds:
                    socket.send_fds(self._sock, [code], fds)
                else:
                    self._sock.sendall(code)
            except OSError as exc:
                raise DeadManError(f"the dead man process (pid {self.pid}) is gone: {exc}") from exc
            if not self._ack.wait_for(lambda: self._acks >= expected or not self._monitor.is_alive(), ACK_TIMEOUT):
                raise DeadManError(f"the dead man process (pid {self.pid}) did not answer within {ACK_TIMEOUT:g} s")

    def _watch(self) -> None:
        """The monitor thread: acknowledgements, and end-of-file when the watcher dies."""
        while True:
            try:
                data = self._sock.recv(64)
            except OSError:
                data = b""
            if not data:
                break
            if READY in data:
                self._ready.set()
            with self._ack:
                self._acks += data.count(DONE)
                self._ack.notify_all()
        with self._ack:
            self._ack.notify_all()
        if not self._disarmed:
            with contextlib.suppress(ChildProcessError, subprocess.TimeoutExpired):
                self.process.wait(ACK_TIMEOUT)  # reap it
            self.on_death()


# -- the watcher process (this file run as a script; standard library only) ------------------------------
def _write_stop(port_fd: int | None, stop_bytes: bytes) -> None:
    if port_fd is None:
        return
    with contextlib.suppress(OSError):
        view = memoryview(stop_bytes)
        while view:
            view = view[os.write(port_fd, view) :]
        if os.isatty(port_fd):
            termios.tcdrain(port_fd)  # the bytes have left the laptop when this returns


def watch(sock: socket.socket, port_fd: int | None, stop_bytes: bytes, freeze_timeout: float) -> None:
    """Serve the driver until it dies (stop and return), disarms (return) or freezes (stop, go on)."""
    state = {"port": port_fd}

    def stop_and_exit(signum: int, frame: object) -> None:  # killed politely: act as if the driver died
        _write_stop(state["port"], stop_bytes)
        os._exit(128 + signum)

    for signum in (signal.SIGTERM, signal.SIGHUP, signal.SIGINT, signal.SIGQUIT):
        signal.signal(signum, stop_and_exit)
    sock.sendall(READY)
    deadline: float | None = None  # armed by the first heartbeat
    while True:
        timeout = None if deadline is None else max(0.0, deadline - time.monotonic())
        readable, _, _ = select.select([sock], [], [], timeout)
        if not readable:  # no heartbeat: the driver is frozen
            _write_stop(state["port"], stop_bytes)
            deadline = None  # once; the next heartbeat re-arms it
            continue
        data, fds, _, _ = socket.recv_fds(sock, 64, 4)
        if not data:  # the driver's process is gone
            _write_stop(state["port"], stop_bytes)
            return
        for code in (data[i : i + 1] for i in range(len(data))):
            if code == BEAT:
                deadline = time.monotonic() + freeze_timeout
            elif code == PORT:
                if state["port"] is not None:
                    os.close(state["port"])
                state["port"] = fds.pop(0) if fds else None
                sock.sendall(DONE)
            elif code == FORGET:
                if state["port"] is not None:
                    os.close(state["port"])
                state["port"] = None
                sock.sendall(DONE)
            elif code == DISARM:
                sock.sendall(DONE)
                return


def _main(argv: list[str]) -> None:
    sock_fd, port_fd, stop_hex, freeze_timeout = argv
    sock = socket.socket(fileno=int(sock_fd))
    watch(sock, int(port_fd), bytes.fromhex(stop_hex), float(freeze_timeout))


if __name__ == "__main__":
    _main(sys.argv[1:])
