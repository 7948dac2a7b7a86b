"""Serve the mock Create 2 on a pseudo-terminal or a TCP socket, with robot time running N times real time.

A background thread runs 15 ms slots of robot time (one every 15/N ms of wall time): the world moves,
stream frames go out, and client bytes are fed to the OI as soon as they arrive. Ground truth goes to
listeners and a JSON-lines file only, never over the robot's port.

Transport details a client may meet:

- pty: the slave is raw and set to 115200 baud; the mock keeps a slave fd open, so a client can close
  and reopen the port. The kernel buffers about 17 KB towards a client that does not read; beyond that
  the mock holds at most :data:`OUTBOX_LIMIT` (1 KB) more and drops the newest (a UART nobody listens
  to loses bytes too; a small limit keeps a slow client from reading stale frames for long); the sim
  thread never blocks on a write. :attr:`MockHandle.dropped_bytes` counts the loss.
- Baud (129) on a pty: the robot changes its rate at once. The mock compares it with the rate the
  client set on its side of the pty (termios); while they differ, bytes the robot sends arrive as
  random garbage and bytes the client sends are dropped (framing errors). Rates Linux has no constant
  for (14400, 28800) are not compared. Reset returns the robot to 115200.
- TCP: 127.0.0.1 only, one client at a time (a second connection is accepted and closed at once); a
  client may reconnect after it or a disconnect fault dropped it; there is no line rate to mismatch.
- RFC 2217 (``rfc2217://127.0.0.1:PORT``, pyserial's ``serial_for_url`` speaks it): TCP as above, plus
  the telnet COM-port options a client uses to set its serial port. The rate the client sets is compared
  with the robot's as on a pty, and its control lines are the cable's: the one :attr:`MockHandle.brc_line`
  names (``rts`` by default, ``dtr``, or None for a cable that does not wire BRC) drives the robot's BRC
  pin, low while the line is asserted (an FTDI's RTS#/DTR# outputs are active low). A client that
  disconnects releases its lines (the kernel deasserts them when a real port closes). This is how a test
  pulses BRC through the same pyserial calls (``port.rts = ...``) a real USB cable gets; a pty cannot
  carry modem lines to the other side.
- A disconnect fault on a pty closes the master: the client's reads fail (like a pulled USB cable) and
  the port cannot be reopened; the robot itself goes on with its last command.
"""

from __future__ import annotations

import json
import math
import os
import select
import socket
import termios
import threading
import time
import tty
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import IO

import numpy as np
from numpy.typing import NDArray
from serial.rfc2217 import PortManager

from antnav.driver.oi.spec import BAUD_RATES, STREAM_PERIOD
from antnav.firmware_mock.create2_world import marking_level
from antnav.firmware_mock.faults import FaultInjector, FaultSpec, parse_faults
from antnav.firmware_mock.oi_robot import DEFAULT_BAUD, BatteryConfig, FirmwareConfig, OIRobot
from antnav.firmware_mock.profiles import PAPER, WorldProfile
from antnav.firmware_mock.sensors import CanLineSensor, CanLineSensorConfig, CliffSensorConfig, CliffSensors
from antnav.firmware_mock.session import MockSession
from antnav.firmware_mock.world import World, build_world
from antnav.localization.boundary_map import BoundaryMap
from antnav.localization.marking import REGION, BoundaryMarking

#: Bytes the mock holds for a slow client beyond what the kernel (pty) or socket buffers.
OUTBOX_LIMIT = 1024
TRUTH_PERIOD = 0.05
TRUTH_FLUSH_EVERY = 20  # lines (1 s of robot time)
#: Seed-sequence spawn keys of the mock's own random streams (the world spawns 0 and 1 from the seed).
CLIFF_STREAM, FAULT_STREAM, LINE_NOISE_STREAM = 0xC11F, 0xFA17, 0x11E
#: If the thread falls this many slots behind the wall clock it lets robot time slip instead of bursting.
MAX_LAG_SLOTS = 8

#: ``listener(robot_time, pose, stream_time)``: the mock's robot time, the true pose, and the serial driver's
#: robot time of the same moment (MockSession.stream_time; None while the robot does not stream).
TruthListener = Callable[[float, NDArray[np.float64], float | None], None]
_SPEEDS = {getattr(termios, f"B{rate}"): rate for rate in BAUD_RATES if hasattr(termios, f"B{rate}")}


def _rng(seed: int, stream: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(stream,)))


class _Outbox:
    """Bytes waiting for a non-blocking write, bounded so a client that stops reading cannot grow it."""

    def __init__(self, limit: int = OUTBOX_LIMIT) -> None:
        self.limit = limit
        self.buffer = bytearray()
        self.dropped = 0

    def push(self, data: bytes) -> None:
        room = self.limit - len(self.buffer)
        if len(data) > room:
            self.dropped += len(data) - room
            data = data[:room]
        self.buffer += data

    def flush(self, write: Callable[[bytes], int]) -> None:
        while self.buffer:
            try:
                written = write(bytes(self.buffer))
            except (BlockingIOError, InterruptedError):
                return
            if written <= 0:
                return
            del self.buffer[:written]


class _PtyTransport:
    def __init__(self) -> None:
        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)
        attrs = termios.tcgetattr(self.slave)
        attrs[4] = attrs[5] = termios.B115200
        termios.tcsetattr(self.slave, termios.TCSANOW, attrs)
        os.set_blocking(self.master, False)
        self.port = os.ttyname(self.slave)
        self.outbox = _Outbox()
        self.connected = True

    def fds(self) -> list[int]:
        return [self.master] if self.connected else []

    def wants_write(self) -> bool:
        return self.connected and bool(self.outbox.buffer)

    def read(self, readable: list[int]) -> bytes:
        if not self.connected or self.master not in readable:
            return b""
        try:
            return os.read(self.master, 4096)
        except (BlockingIOError, InterruptedError):
            return b""

    def write(self, data: bytes) -> None:
        if self.connected:
            self.outbox.push(data)
            self.outbox.flush(lambda b: os.write(self.master, b))

    def flush(self) -> None:
        if self.connected:
            self.outbox.flush(lambda b: os.write(self.master, b))

    def line_changes(self) -> list[tuple[str, bool]]:
        """A pty carries no modem lines to this side."""
        return []

    def client_baud(self) -> int | None:
        """The rate the client set on its end of the pty (None when Linux cannot tell it)."""
        if not self.connected:
            return None
        return _SPEEDS.get(termios.tcgetattr(self.slave)[5])

    def disconnect(self) -> None:
        if self.connected:
            os.close(self.master)
            self.connected = False

    def close(self) -> None:
        self.disconnect()
        os.close(self.slave)


class _RemotePort:
    """The serial port an RFC 2217 client configures (pyserial's PortManager sets its attributes): its rate
    and the control-line changes, in order, for the sim thread to apply to the robot."""

    def __init__(self) -> None:
        self.baudrate: int | None = None  # None until the client has said
        self.bytesize, self.parity, self.stopbits = 8, "N", 1
        self.xonxoff = self.rtscts = self.break_condition = False
        self.cts = self.dsr = self.ri = self.cd = False
        self.lines = {"rts": False, "dtr": False}
        self.changes: list[tuple[str, bool]] = []

    @property
    def rts(self) -> bool:
        return self.lines["rts"]

    @rts.setter
    def rts(self, asserted: bool) -> None:
        self._set("rts", asserted)

    @property
    def dtr(self) -> bool:
        return self.lines["dtr"]

    @dtr.setter
    def dtr(self, asserted: bool) -> None:
        self._set("dtr", asserted)

    def _set(self, line: str, asserted: bool) -> None:
        if self.lines[line] != asserted:
            self.lines[line] = asserted
            self.changes.append((line, asserted))

    def release(self) -> None:
        """The client is gone: its lines drop, as a real port's do when it is closed."""
        for line in self.lines:
            self._set(line, False)

    def reset_input_buffer(self) -> None:
        """Nothing is buffered towards the robot: bytes are fed to it as they arrive."""

    def reset_output_buffer(self) -> None:
        """Nothing is buffered towards the client beyond the outbox, which a purge need not empty."""


class _RawWriter:
    """PortManager's connection: telnet negotiation goes out unescaped, next to the data."""

    def __init__(self, transport: _TcpTransport) -> None:
        self.transport = transport

    def write(self, data: bytes) -> None:
        self.transport.push_raw(data)


class _TcpTransport:
    def __init__(self, host: str, port: int, rfc2217: bool = False) -> None:
        if host not in ("127.0.0.1", "localhost"):
            raise ValueError(f"the TCP mock listens on 127.0.0.1 only, not {host!r} (it has no authentication)")
        self.listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            self.listener.bind(("127.0.0.1", port))
        except OSError as exc:
            self.listener.close()
            raise ValueError(f"cannot listen on 127.0.0.1:{port}: {exc.strerror}; choose another port") from None
        self.listener.listen(1)
        self.listener.setblocking(False)
        scheme = "rfc2217" if rfc2217 else "socket"
        self.port = f"{scheme}://127.0.0.1:{self.listener.getsockname()[1]}"
        self.client: socket.socket | None = None
        self.outbox = _Outbox()
        self.rfc2217 = rfc2217
        self.remote = _RemotePort()
        self._manager: PortManager | None = None

    def fds(self) -> list[int]:
        fds = [self.listener.fileno()]
        if self.client is not None:
            fds.append(self.client.fileno())
        return fds

    def wants_write(self) -> bool:
        return self.client is not None and bool(self.outbox.buffer)

    def read(self, readable: list[int]) -> bytes:
        if self.listener.fileno() in readable:
            self._accept()
        if self.client is None or self.client.fileno() not in readable:
            return b""
        try:
            data = self.client.recv(4096)
        except (BlockingIOError, InterruptedError):
            return b""
        except OSError:
            data = b""
        if not data:
            self.disconnect()
        if self._manager is not None:
            return b"".join(self._manager.filter(data))
        return data

    def _accept(self) -> None:
        try:
            conn, _ = self.listener.accept()
        except (BlockingIOError, InterruptedError):
            return
        if self.client is not None:
            conn.close()  # one client at a time
            return
        conn.setblocking(False)
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.client = conn
        self.outbox = _Outbox()
        if self.rfc2217:
            self.remote.baudrate = None
            self._manager = PortManager(self.remote, _RawWriter(self))  # starts the telnet negotiation

    def write(self, data: bytes) -> None:
        if self._manager is not None:
            data = data.replace(b"\xff", b"\xff\xff")  # IAC is doubled in a telnet data stream
        self.push_raw(data)

    def push_raw(self, data: bytes) -> None:
        if self.client is not None:
            self.outbox.push(data)
            self.flush()

    def flush(self) -> None:
        if self.client is None:
            return
        try:
            self.outbox.flush(self.client.send)
        except OSError:
            self.disconnect()

    def client_baud(self) -> int | None:
        return self.remote.baudrate if self._manager is not None else None

    def line_changes(self) -> list[tuple[str, bool]]:
        """Control lines the client set since the last call, in order: (``rts``/``dtr``, asserted)."""
        changes, self.remote.changes = self.remote.changes, []
        return changes

    def disconnect(self) -> None:
        if self.client is not None:
            self.client.close()
            self.client = None
        if self._manager is not None:
            self._manager = None
            self.remote.release()

    def close(self) -> None:
        self.disconnect()
        self.listener.close()


class MockHandle:
    """A running mock robot: its port, its robot time and the ground truth no driver may see."""

    def __init__(
        self,
        session: MockSession,
        transport: _PtyTransport | _TcpTransport,
        speed: float,
        line_noise: np.random.Generator,
        truth_out: IO[str] | None,
        on_close: Callable[[], None] | None = None,
        brc_line: str | None = "rts",
    ) -> None:
        self.session = session
        #: The client's control line the simulated cable wires to BRC (RFC 2217 only; None: not wired).
        self.brc_line = brc_line
        self.oi: OIRobot = session.robot
        self.world: World = session.robot.world
        self.port = transport.port
        self.speed = speed
        #: Held by the sim thread while it touches the robot; hold it to inspect or change ``oi``/``world``.
        self.lock = threading.RLock()
        self._transport: _PtyTransport | _TcpTransport | None = transport
        self._line_noise = line_noise
        self._truth_out = truth_out
        self._truth_lines = 0
        self._on_close = on_close
        self._listeners: list[TruthListener] = []
        self._truth = (0.0, self.world.pose.copy())
        self._stop = threading.Event()
        self._error: BaseException | None = None
        self._write_truth(0.0, self.world.pose)
        self.oi.add_observer(TRUTH_PERIOD, self._on_truth)
        self._thread = threading.Thread(target=self._run, name="antnav-mock", daemon=True)
        self._thread.start()

    # -- public API ----------------------------------------------------------------------------------
    @property
    def robot_time(self) -> float:
        return self.session.robot_time

    @property
    def baud(self) -> int:
        """The robot's current serial rate (changed by Baud, 129)."""
        return self.oi.baud

    @property
    def control_lines(self) -> dict[str, bool]:
        """The RFC 2217 client's control lines as it set them last (``rts``, ``dtr``: asserted); {} otherwise."""
        transport = self._transport
        return dict(transport.remote.lines) if isinstance(transport, _TcpTransport) and transport.rfc2217 else {}

    @property
    def dropped_bytes(self) -> int:
        """Bytes lost because the client did not read them fast enough (see the module text)."""
        return self._transport.outbox.dropped if self._transport is not None else 0

    def truth(self) -> tuple[float, NDArray[np.float64]]:
        """(robot_time, true pose (x, y, theta)) at the last 50 ms grid point."""
        with self.lock:
            t, pose = self._truth
            return t, pose.copy()

    def add_truth_listener(self, listener: TruthListener) -> None:
        """Call ``listener(robot_time, pose, stream_time)`` every 50 ms of robot time (from the sim thread: be
        quick); see :data:`TruthListener`."""
        with self.lock:
            self._listeners.append(listener)

    @property
    def running(self) -> bool:
        return self._thread.is_alive()

    def wait(self, timeout: float | None = None) -> bool:
        """Block until the sim thread ends (it only ends on stop() or an error); True if it ended."""
        self._thread.join(timeout)
        return not self._thread.is_alive()

    def stop(self) -> None:
        """Stop the thread and close the port and files; re-raises an error the sim thread died of."""
        self._stop.set()
        if self._thread is not threading.current_thread():
            self._thread.join()
        if self._transport is not None:
            self._transport.close()
            self._transport = None
        if self._truth_out is not None:
            self._truth_out.close()
            self._truth_out = None
        if self._on_close is not None:
            self._on_close()
            self._on_close = None
        if self._error is not None:
            error, self._error = self._error, None
            raise error

    # -- sim thread ----------------------------------------------------------------------------------
    def _run(self) -> None:
        try:
            self._loop()
        except BaseException as exc:  # surfaced by stop(); the thread must not die silently
            self._error = exc

    def _loop(self) -> None:
        period = STREAM_PERIOD / self.speed
        transport = self._transport
        assert transport is not None
        next_slot = time.monotonic() + period
        while not self._stop.is_set():
            timeout = max(0.0, next_slot - time.monotonic())
            fds = transport.fds()
            writers = fds[-1:] if transport.wants_write() else []
            if fds:
                readable, _, _ = select.select(fds, writers, [], timeout)
            else:
                time.sleep(timeout)
                readable = []
            data = transport.read(readable)
            self._apply_lines(transport)
            if data and self._baud_matches(transport):
                with self.lock:
                    answer = self.session.receive(data)
                self._send(transport, answer)
            transport.flush()
            now = time.monotonic()
            if now >= next_slot:
                with self.lock:
                    result = self.session.slot()
                self._send(transport, result.data)
                if result.disconnect:
                    transport.disconnect()
                next_slot += period
                if now - next_slot > MAX_LAG_SLOTS * period:
                    next_slot = now + period

    def _apply_lines(self, transport: _PtyTransport | _TcpTransport) -> None:
        """The cable's BRC wire follows the client's line: low while it is asserted."""
        for line, asserted in transport.line_changes():
            if line == self.brc_line:
                with self.lock:
                    self.oi.set_brc(asserted, self.session.robot_time)

    def _baud_matches(self, transport: _PtyTransport | _TcpTransport) -> bool:
        client = transport.client_baud()
        return client is None or client == self.oi.baud

    def _send(self, transport: _PtyTransport | _TcpTransport, data: bytes) -> None:
        if not data:
            return
        if not self._baud_matches(transport):
            data = self._line_noise.integers(0, 256, len(data), dtype=np.uint8).tobytes()
        transport.write(data)

    def _on_truth(self, robot_time: float) -> None:
        pose = self.world.pose.copy()
        stream_time = self.session.stream_time(robot_time)
        self._truth = (robot_time, pose)
        self._write_truth(robot_time, pose, stream_time)
        for listener in self._listeners:
            listener(robot_time, pose.copy(), stream_time)

    def _write_truth(self, robot_time: float, pose: NDArray[np.float64], stream_time: float | None = None) -> None:
        if self._truth_out is None:
            return
        left, right = self.oi.wheel_speeds
        line = {
            "robot_time": round(robot_time, 6),
            "x": float(pose[0]),
            "y": float(pose[1]),
            "theta": float(pose[2]),
            # What the motors do and the OI mode: how a test sees that the wheels stopped and the robot
            # was left in Passive (0 Off, 1 Passive, 2 Safe, 3 Full), whoever sent the stop.
            "left": float(left),
            "right": float(right),
            "mode": int(self.oi.mode),
            # CLOCK_MONOTONIC is one clock for every process on the machine: a reader in another process
            # pairs its samples (RobotSample.wall_time) with the truth of the same moment ...
            "wall_time": time.monotonic(),
            # ... and the serial driver's robot time of this moment pairs them exactly (MockSession.stream_time).
            "stream_time": None if stream_time is None else round(stream_time, 6),
        }
        self._truth_out.write(json.dumps(line) + "\n")
        self._truth_lines += 1
        if self._truth_lines % TRUTH_FLUSH_EVERY == 0:
            self._truth_out.flush()


def build_session(
    boundary: BoundaryMap,
    *,
    noise: float = 0.1,
    seed: int = 0,
    start: Sequence[float] | None = None,
    faults: str | FaultSpec | None = None,
    cliff: CliffSensorConfig | None = None,
    battery: BatteryConfig | None = None,
    firmware: FirmwareConfig | None = None,
    world: WorldProfile = PAPER,
    marking: BoundaryMarking = REGION,
) -> MockSession:
    """The sans-I/O robot :func:`serve_mock` serves, for tests that step it with robot time.

    ``world`` is the profile (firmware_mock.profiles); with create2 the cliff sensors' levels and the
    firmware's cliff threshold default to the profile's mean levels. ``marking`` is how the boundary is
    marked on the floor (a floor change or tape, localization.marking).
    """
    if not 0.0 <= noise <= 1.0:
        raise ValueError(f"noise factor {noise} must be within 0..1")
    rng = np.random.default_rng(seed)
    pose = None
    if start is not None:
        pose = np.asarray(start, dtype=float)
        if pose.shape != (3,) or not np.all(np.isfinite(pose)):
            raise ValueError(f"start pose must be three finite numbers x,y,theta, got {start!r}")
    simulated = build_world(world, boundary, rng, noise, pose, marking)
    cliff_config = cliff or _cliff_config(world, noise, marking)
    robot = OIRobot(simulated, CliffSensors(cliff_config, _rng(seed, CLIFF_STREAM)), battery, firmware=firmware)
    spec = faults if isinstance(faults, FaultSpec) else parse_faults(faults)
    injector = None if spec.empty else FaultInjector(spec, _rng(seed, FAULT_STREAM))
    return MockSession(robot, injector)


def _cliff_config(world: WorldProfile, noise: float, marking: BoundaryMarking) -> CliffSensorConfig:
    if world.name == "paper":
        return CliffSensorConfig(noise_factor=noise)
    return CliffSensorConfig(
        field_level=world.number("field_level"),
        outside_level=marking_level(world, marking),
        sigma=world.number("signal_sigma"),
        noise_factor=noise,
    )


@contextmanager
def serve_mock(
    boundary: BoundaryMap,
    *,
    transport: str = "pty",
    host: str = "127.0.0.1",
    port: int = 0,
    speed: float = 1.0,
    noise: float = 0.1,
    seed: int = 0,
    start: Sequence[float] | None = None,
    faults: str | FaultSpec | None = None,
    truth_file: str | Path | None = None,
    can: CanLineSensorConfig | None = None,
    cliff: CliffSensorConfig | None = None,
    battery: BatteryConfig | None = None,
    firmware: FirmwareConfig | None = None,
    brc_line: str | None = "rts",
    world: WorldProfile = PAPER,
    marking: BoundaryMarking = REGION,
) -> Iterator[MockHandle]:
    """Run a mock Create 2 until the ``with`` block ends; yields its :class:`MockHandle`.

    ``speed`` N runs robot time N times faster than the wall clock. ``start`` None draws a random start
    pose from ``seed``. ``faults`` is a spec string (firmware_mock.faults). ``can`` adds the external
    line sensor on a python-can bus. ``world`` is the world profile (firmware_mock.profiles). ``transport``
    ``rfc2217`` is TCP with the cable's control lines; ``brc_line`` is the one wired to BRC. ``firmware``
    sets the power-on baud, home base and chargers.
    """
    if not (math.isfinite(speed) and speed > 0.0):
        raise ValueError(f"speed {speed} must be a positive number (1 = real time)")
    if transport not in ("pty", "tcp", "rfc2217"):
        raise ValueError(f"transport {transport!r} must be 'pty', 'tcp' or 'rfc2217'")
    if brc_line not in ("rts", "dtr", None):
        raise ValueError(f"BRC line {brc_line!r} must be 'rts', 'dtr' or None (not wired)")
    # The simulation thread gets its own polygon: the caller's may be in use by a localizer thread.
    session = build_session(
        boundary.copy(),
        noise=noise,
        seed=seed,
        start=start,
        faults=faults,
        cliff=cliff,
        battery=battery,
        firmware=firmware,
        world=world,
        marking=marking,
    )
    link = _PtyTransport() if transport == "pty" else _TcpTransport(host, port, rfc2217=transport == "rfc2217")
    truth_out = None
    bus = None
    try:
        truth_out = open(truth_file, "w", encoding="utf-8") if truth_file is not None else None  # noqa: SIM115
        if can is not None:
            import can as python_can

            bus = python_can.Bus(interface=can.interface, channel=can.channel)
            line_sensor = CanLineSensor(can, bus, noise)
            session.robot.add_observer(can.period, lambda t: line_sensor.sample(session.robot.world))
    except BaseException:
        link.close()
        if truth_out is not None:
            truth_out.close()
        raise
    handle = MockHandle(
        session,
        link,
        speed,
        _rng(seed, LINE_NOISE_STREAM),
        truth_out,
        on_close=bus.shutdown if bus is not None else None,
        brc_line=brc_line,
    )
    try:
        yield handle
    finally:
        handle.stop()


__all__ = ["DEFAULT_BAUD", "MockHandle", "build_session", "serve_mock"]
