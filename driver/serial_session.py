"""The serial link to a Create 2: one port, atomic command writes, and a reader thread.

``serial.serial_for_url`` opens the port, so ``/dev/ttyUSB0``, a pseudo-terminal path (the mock),
``socket://host:port`` and ``rfc2217://host:port`` (a remote serial port with its control lines: ser2net,
or the mock) all work. 8N1 is set explicitly (libcreate once confused opcodes 7 and 135 on a
port left at another setting). The reader thread reads ``max(1, in_waiting)`` bytes with a short
timeout (``inter_byte_timeout`` does nothing on POSIX) and hands them, with the monotonic time they
arrived, to a :class:`LinkHandler`; it never blocks the caller's loop. When the port fails (cable pulled,
mock stopped) it closes it, tells the handler, and tries to reopen it every ``reopen_interval``.

Writes happen under a lock, one whole command per ``write``: a command cut short makes the OI swallow
whatever follows as its data (spec p.8). If a write is interrupted (Ctrl-C in the middle), the session
marks itself desynchronised; :attr:`RESYNC` bytes then complete any pending command harmlessly.

Control lines: pyserial asserts RTS and DTR when it opens a port; lines named in ``idle_lines`` are held
deasserted from the open on instead (the line that drives the robot's BRC pin must idle high, see
:mod:`antnav.driver.brc`); :meth:`SerialSession.set_line` changes one. On a real USB serial port the
driver asks for the kernel's low-latency mode (an FTDI's latency timer at 1 ms instead of 16 ms, which
otherwise holds each 15 ms frame back), best effort: a pty or a socket has none.
"""

from __future__ import annotations

import contextlib
import errno
import threading
import time
from typing import Protocol

import serial

from antnav.driver.errors import PortBusy, PortClosed, PortPermissionDenied, port_not_found
from antnav.driver.interface import RobotError

READ_TIMEOUT = 0.01
WRITE_TIMEOUT = 0.5
REOPEN_INTERVAL = 0.5
#: Zero bytes complete any unfinished command (the longest, Song, takes 34 data bytes) as data that does
#: nothing (velocity 0, LEDs off, rests); as opcodes they are ignored. Send Start after them.
RESYNC = bytes(35)


class LinkHandler(Protocol):
    """What the reader thread calls (from its own thread; keep it quick and never let it raise)."""

    def on_bytes(self, data: bytes, wall_time: float) -> None: ...

    def on_idle(self, wall_time: float) -> None:
        """Called after every read (about every 10 ms even when nothing arrives): watchdogs go here."""
        ...

    def on_disconnect(self, error: Exception) -> None: ...

    def on_reconnect(self) -> None: ...


def open_port(url: str, baud: int, idle_lines: tuple[str, ...] = ()) -> serial.SerialBase:
    """Open ``url`` at ``baud`` 8N1, no flow control, ``idle_lines`` deasserted; failures are one-line RobotErrors."""
    try:
        port = serial.serial_for_url(
            url,
            baudrate=baud,
            bytesize=serial.EIGHTBITS,
            parity=serial.PARITY_NONE,
            stopbits=serial.STOPBITS_ONE,
            xonxoff=False,
            rtscts=False,
            dsrdtr=False,
            timeout=READ_TIMEOUT,
            # pyserial's RFC 2217 client has no write timeout (its socket's own is 5 s)
            write_timeout=None if url.startswith("rfc2217://") else WRITE_TIMEOUT,
            exclusive=True,
            do_not_open=True,
        )
        for line in idle_lines:
            setattr(port, line, False)  # applied by open(): no glitch on the line
        port.open()
    except ValueError as exc:
        raise RobotError(
            f"cannot use port {url!r}: {exc} (give /dev/ttyUSB0, a pty path or socket://host:port)"
        ) from None
    except serial.SerialException as exc:
        raise _open_error(url, exc) from None
    with contextlib.suppress(AttributeError, NotImplementedError, ValueError):
        port.set_low_latency_mode(True)  # type: ignore[attr-defined]  # Linux serial devices only
    return port


def _open_error(url: str, exc: serial.SerialException) -> RobotError:
    code = exc.errno
    text = str(exc)
    if code == errno.ENOENT:
        return port_not_found(url)
    if code == errno.EACCES:
        return PortPermissionDenied(
            f"permission denied on {url}: add yourself to the dialout group (sudo usermod -aG dialout $USER), "
            "then log out and in again"
        )
    if code in (errno.EBUSY, errno.EAGAIN) or "exclusively lock" in text:
        return PortBusy(
            f"serial port {url} is busy: another program (a second antnav, minicom, ModemManager) has it open"
        )
    if "Connection refused" in text:
        return PortClosed(
            f"nothing listens at {url} (connection refused): start the robot's server or `antnav mock --tcp`"
        )
    return RobotError(f"cannot open {url}: {text}")


class SerialSession:
    """One open port plus its reader thread; see the module docstring."""

    def __init__(
        self,
        url: str,
        baud: int,
        handler: LinkHandler,
        reopen_interval: float = REOPEN_INTERVAL,
        idle_lines: tuple[str, ...] = (),
    ) -> None:
        self.url = url
        self.baud = baud
        self.idle_lines = idle_lines
        self.handler = handler
        self.reopen_interval = reopen_interval
        self.bytes_received = 0
        self.bytes_sent = 0
        self.desynchronised = False
        self.handler_errors = 0
        self.last_handler_error: Exception | None = None
        #: Held for each write; hold it to make a check and a command one step (the safety watchdogs do).
        self.lock = threading.RLock()
        self._write_lock = self.lock
        self._closing = threading.Event()
        self._port: serial.SerialBase | None = open_port(url, baud, idle_lines)
        self._thread = threading.Thread(target=self._run, name=f"antnav-serial-{url}", daemon=True)

    @property
    def is_open(self) -> bool:
        return self._port is not None

    def fileno(self) -> int | None:
        """The open port's file descriptor (None while it is closed, or for a URL without one, like loop://)."""
        port = self._port
        if port is None:
            return None
        try:
            return port.fileno()
        except (AttributeError, OSError, ValueError):  # pyserial's loop:// and friends have none
            pass
        remote = getattr(port, "_socket", None)  # RFC 2217: the TCP connection carries the robot's bytes
        return remote.fileno() if remote is not None else None

    def start(self) -> None:
        self._thread.start()

    # -- writing ----------------------------------------------------------------------------------------
    def write(self, command: bytes, *, drain: bool = True) -> None:
        """Write one complete command atomically; PortClosed while the port is down.

        ``drain`` waits until the bytes have left the laptop (tcdrain), so a stop has really gone out when
        this returns. The loop's per-tick drive commands skip it: the kernel sends them anyway, and the wait
        (~0.4 ms for 5 bytes at 115200 baud) was the largest part of a tick at speed 20.
        """
        with self._write_lock:
            port = self._port
            if port is None:
                raise PortClosed(f"serial port {self.url} is closed (cable pulled? robot off?); reconnecting")
            if self.desynchronised:
                self._send(port, RESYNC, drain)
                self.desynchronised = False
            self._send(port, command, drain)

    def _send(self, port: serial.SerialBase, data: bytes, drain: bool) -> None:
        self.desynchronised = True  # until the whole write returned
        try:
            port.write(data)
            if drain:
                port.flush()
        except (serial.SerialException, OSError) as exc:
            raise PortClosed(f"writing to {self.url} failed ({exc}); reconnecting") from None
        self.desynchronised = False
        self.bytes_sent += len(data)

    def set_baud(self, rate: int) -> None:
        """Talk at ``rate`` from now on (and after a reopen)."""
        with self._write_lock:
            self.baud = rate
            if self._port is not None:
                try:
                    self._port.baudrate = rate
                except (serial.SerialException, OSError, ValueError) as exc:
                    raise PortClosed(f"cannot set {self.url} to {rate} baud ({exc}); reconnecting") from None

    def set_line(self, line: str, asserted: bool) -> None:
        """Assert or deassert the control line ``rts`` or ``dtr``; RobotError when the port has no such line."""
        with self._write_lock:
            if self._port is None:
                raise PortClosed(f"serial port {self.url} is closed; reconnecting")
            try:
                setattr(self._port, line, asserted)
            except (serial.SerialException, OSError, ValueError) as exc:
                raise RobotError(
                    f"cannot set {line.upper()} on {self.url} ({exc}): this port has no {line.upper()} line "
                    "(a pseudo-terminal or socket:// has none); pass --brc none"
                ) from None

    # -- reading ----------------------------------------------------------------------------------------
    def _run(self) -> None:
        while not self._closing.is_set():
            port = self._port
            if port is None:
                if self._closing.wait(self.reopen_interval):
                    break
                self._try_reopen()
                continue
            try:
                data = port.read(max(1, port.in_waiting))
            except (serial.SerialException, OSError, TypeError, AttributeError) as exc:
                # TypeError/AttributeError: pyserial racing with its own close on a dead descriptor
                if self._closing.is_set():
                    break
                self._drop_port(exc)
                continue
            now = time.monotonic()
            if data:
                self.bytes_received += len(data)
                self._call(self.handler.on_bytes, data, now)
            self._call(self.handler.on_idle, now)

    def _call(self, method, *args) -> None:  # type: ignore[no-untyped-def]
        try:
            method(*args)
        except Exception as exc:  # the reader must survive a handler bug; the handler reports it
            self.handler_errors += 1
            self.last_handler_error = exc

    def _drop_port(self, exc: Exception) -> None:
        with self._write_lock:
            port, self._port = self._port, None
            if port is not None:
                with contextlib.suppress(serial.SerialException, OSError):
                    port.close()
        self._call(self.handler.on_disconnect, exc)

    def _try_reopen(self) -> None:
        try:
            port = open_port(self.url, self.baud, self.idle_lines)
        except RobotError:
            self._call(self.handler.on_idle, time.monotonic())
            return
        with self._write_lock:
            self._port = port
            self.desynchronised = True  # the robot may be in the middle of a command we never finished
        self._call(self.handler.on_reconnect)

    def close(self) -> None:
        """Stop the reader thread and close the port (idempotent)."""
        self._closing.set()
        if self._thread.is_alive() and self._thread is not threading.current_thread():
            self._thread.join(timeout=2.0)
        with self._write_lock:
            port, self._port = self._port, None
        if port is not None:
            with contextlib.suppress(serial.SerialException, OSError):
                port.close()
