"""The iRobot Create 2 over its serial Open Interface, as a :class:`antnav.driver.interface.Robot`.

Connect: Start and a stream of the packets below every 15 ms, in Passive first: a robot on a powered
charger (its home base, or the charger's plug; packets 34 and 21) is refused with :class:`RobotCharging`
before it could move, and left in Passive to charge. Then **Full** mode (Safe mode would stop the motors
and drop to Passive at every cliff crossing, and a cliff sensor is our boundary sensor), verified from
packet 35. A robot that started at 19200 baud (``baud=19200``: Clean held 10 s at power-off) is switched
to 115200 first with the Baud command (129), and the port with it: the loop's 52-byte frame needs more
than the 28 bytes a 15 ms slot carries at 19200. A robot that does not answer is woken by a pulse on its
BRC pin when the cable wires it to a control line (``brc="rts"``/``"dtr"``, :mod:`antnav.driver.brc`),
which also keeps a robot held in Passive from falling asleep after 5 minutes. ``drive=False`` opens a
read-only session that stays in Passive (``antnav status``).

Full mode has no built-in safety, so the driver does it in software, on the reader thread, for every
frame (see :class:`SafetyConfig`):

- wheel drop (packet 7 bits 2-3), bumper (bits 0-1, configurable), an unrequested mode change (a button,
  the dock, a low battery; packet 35), a charger appearing (34: :class:`ChargerConnected`), a low battery
  (25/26: :class:`LowBattery`): the wheels are stopped at once and a :class:`SafetyStop` is latched:
  ``next_sample`` raises it once, ``drive`` raises it until :meth:`Create2.rearm`. After a mode change
  the robot is left stopped in Passive.
- no valid frame for ``stream_timeout`` (100 ms wall time): the wheels are stopped, ``next_sample``
  raises :class:`RobotTimeout` once, ``drive`` keeps the wheels stopped (without raising: ``next_sample``
  reports the loss, and a command racing with the report must not end a run; the same for a write to a
  port that just failed), and if the silence lasts, the driver tries to recover every
  ``recovery_interval``: Start, Full and Stream again (the session reopens a failed port). Once frames
  come back, driving works again.
- no ``drive`` call for ``command_timeout`` while moving (the loop hung): the wheels are stopped.

Exit of the context manager, :meth:`close`, any exception through ``with``, Ctrl-C, SIGTERM, SIGHUP and
SIGQUIT (turned into ``SystemExit`` while a Create2 is open in the main thread) and interpreter exit all
stop the wheels, pause the stream and leave the robot in Passive (Start, 128) so it charges; after
:meth:`Create2.seek_dock` they leave it to its own docking behaviour instead. Deaths no
handler sees (SIGKILL, the OOM killer, a native crash) and freezes (SIGSTOP, Ctrl-Z) are covered by the
dead man (:mod:`antnav.driver.dead_man`), a watcher process started with the port that sends the same stop
(:data:`DEAD_MAN_STOP`) the moment this process is gone; when the watcher dies instead, the driver stops
the wheels and latches a :class:`SafetyStop`, so the run ends and the robot is left in Passive.

Robot time: stream slots of 15 ms counted since the stream started, from the frames themselves (each
good frame is one slot; slots lost to damaged frames are estimated from the garbage bytes between good
frames, see :mod:`antnav.driver.oi.stream`). It is a function of the received bytes only, so a mock running N
times faster clocks the loop N times faster and a replayed log gives the same times. A stall (the robot
sends nothing at all) does not advance it.
"""

from __future__ import annotations

import atexit
import collections
import contextlib
import dataclasses
import math
import signal
import threading
import time
import weakref
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from types import FrameType, TracebackType

from antnav.driver.brc import BRC_LINES, WAKE_BOOT, WAKE_PULSE, KeepAwake, brc_problem
from antnav.driver.dead_man import DeadMan, DeadManError
from antnav.driver.errors import (
    ChargerConnected,
    LowBattery,
    PortClosed,
    RobotCharging,
    RobotModeError,
    RobotNotAnswering,
    StreamTooLarge,
    WrongBaud,
)
from antnav.driver.floor_signal import DEFAULT_CLIFF_SENSOR, FloorSignal, FloorSpec, open_floor_signal
from antnav.driver.interface import RobotError, RobotSample, RobotTimeout, SafetyStop
from antnav.driver.oi import codec
from antnav.driver.oi.spec import (
    BAUD_RATES,
    BAUD_SETTLE,
    DEFAULT_BAUD,
    HOME_BASE,
    INTERNAL_CHARGER,
    STREAM_PERIOD,
    ChargingState,
    OIMode,
)
from antnav.driver.oi.stream import StreamParser
from antnav.driver.robot_model import CREATE2, RobotModel
from antnav.driver.serial_session import RESYNC, SerialSession
from antnav.driver.status import charging_state_name

#: What the loop and the safety checks need, in this order: bumps and wheel drops, cliff bits,
#: charging state, voltage, charge, capacity, cliff signals, charger sources, mode, requested wheel
#: velocities, encoders. n = 49, a 52-byte frame: well inside the 172 bytes of a slot at 115200 baud.
LOOP_PACKETS: tuple[int, ...] = (7, 9, 10, 11, 12, 21, 22, 25, 26, 28, 29, 30, 31, 34, 35, 41, 42, 43, 44)

#: 15 ms: robot time = slot * SLOT_MS / 1000 is exact to the millisecond (no accumulated 0.015s).
SLOT_MS = round(STREAM_PERIOD * 1000)
WHEEL_DROPS = 0x0C
BUMPS = 0x03
#: Samples kept for a consumer that falls behind (about 4 s of frames at real time); the oldest go first.
QUEUE_LENGTH = 256
#: Connect: attempts of Start/Full/Stream, and how long each waits for a frame in Full mode.
CONNECT_ATTEMPTS = 3
CONNECT_WAIT = 1.0
#: query_mode(): how long to wait for the one-byte answer.
QUERY_WAIT = 0.3
#: reset(): the banner is complete once the robot has been silent this long (at most RESET_WAIT).
RESET_QUIET = 0.5
RESET_WAIT = 10.0
#: Pause after a mode command before the next command (the older SCI spec asks for >= 20 ms).
MODE_SETTLE = 0.05
#: The stream always runs at this rate: a robot found at a lower one is switched (Baud, 129).
STREAM_BAUD = DEFAULT_BAUD
#: Packet 21 states that mean a charger is connected (Fault is left out: a battery fault without a charger
#: must not keep the robot from driving forever).
CHARGER_STATES = frozenset(
    {ChargingState.RECONDITIONING, ChargingState.FULL_CHARGING, ChargingState.TRICKLE, ChargingState.WAITING}
)
#: close(): how long to wait for a frame that confirms the wheels stopped.
STOP_CONFIRM_WAIT = 0.2
#: What the dead man writes when this process is gone or frozen: complete any half-written command, stop
#: the wheels and Start, which leaves the robot in Passive so it charges. The stream goes on: a frozen
#: driver that wakes up reads Passive in the next frame and ends the run instead of driving on.
DEAD_MAN_STOP = RESYNC + codec.drive_direct(left=0, right=0) + codec.start()
#: Signals that end a run like Ctrl-C: the service manager's stop, a closed terminal or SSH link, Ctrl-\.
TERMINATION_SIGNALS = (signal.SIGTERM, signal.SIGHUP, signal.SIGQUIT)


@dataclass(frozen=True)
class SafetyConfig:
    """The safety the robot does not do in Full mode; times are wall seconds."""

    stop_on_bump: bool = True
    #: No valid frame for this long: stop, report, recover.
    stream_timeout: float = 0.1
    #: No drive() for this long while the wheels turn: stop (None: never).
    command_timeout: float | None = 0.5
    #: Stop when charge / capacity (packets 25/26) falls below this.
    low_battery_fraction: float = 0.1
    #: After a mode command, packet 35 may show the old mode this long.
    mode_grace: float = 0.3
    recovery_interval: float = 0.5


_OPEN_ROBOTS: weakref.WeakSet[Create2] = weakref.WeakSet()


@atexit.register
def _close_open_robots() -> None:
    for robot in list(_OPEN_ROBOTS):
        robot.close()


class Create2:
    """An iRobot Create 2 on a serial port; see the module docstring for connection, safety and time."""

    #: The robot streams on its own clock (see :attr:`antnav.driver.interface.Robot.real_time`).
    real_time = True

    def __init__(
        self,
        port: str,
        floor: FloorSignal | FloorSpec | str = f"cliff:{DEFAULT_CLIFF_SENSOR}",
        *,
        baud: int = DEFAULT_BAUD,
        brc: str | None = None,
        safety: SafetyConfig | None = None,
        model: RobotModel = CREATE2,
        max_speed: float | None = None,
        extra_packets: tuple[int, ...] = (),
        drive: bool = True,
    ) -> None:
        """``baud``: the rate the robot talks at now (115200, or 19200; the stream runs at 115200 either
        way). ``brc``: the control line wired to BRC (``rts``, ``dtr``) or None. ``max_speed`` (m/s) caps
        the faster wheel of every drive command, both wheels scaled together so the curvature stays.
        ``extra_packets`` are streamed besides the loop's. ``drive=False``: a read-only session in Passive."""
        if baud not in BAUD_RATES or baud > STREAM_BAUD:
            raise ValueError(f"baud {baud} is not one the OI starts at (115200 or 19200)")
        if brc is not None and brc not in BRC_LINES:
            raise ValueError(f"BRC line {brc!r} must be one of {', '.join(BRC_LINES)} or None")
        if max_speed is not None and not 0.0 < max_speed <= model.max_wheel_speed:
            raise ValueError(f"max speed {max_speed} m/s must be within (0, {model.max_wheel_speed}]")
        self.port = port
        self.baud = baud
        self.brc = brc
        self.safety = safety or SafetyConfig()
        self.model = model
        self.drives = drive
        #: The model the drive commands are computed with: its wheel limit is ``max_speed`` when given, so both
        #: wheels are scaled down together beyond it and every command keeps its curvature.
        self.command_model = model if max_speed is None else dataclasses.replace(model, max_wheel_speed=max_speed)
        self.floor = open_floor_signal(floor)
        self.sensor_offset = self.floor.offset
        self.packet_ids = tuple(dict.fromkeys((*LOOP_PACKETS, *self.floor.packet_ids, *extra_packets)))
        length = codec.stream_frame_length(self.packet_ids)
        capacity = codec.slot_capacity(STREAM_BAUD)
        if length > capacity:
            self.floor.close()
            raise StreamTooLarge(
                f"the stream needs {length} bytes per 15 ms frame but only {capacity} fit at {STREAM_BAUD} baud "
                "(the robot would corrupt it): request fewer packets"
            )
        self.parser = StreamParser(self.packet_ids)
        self._cond = threading.Condition()
        self._queue: collections.deque[RobotSample | RobotError] = collections.deque(maxlen=QUEUE_LENGTH)
        self.latest: RobotSample | None = None
        self.samples_dropped = 0
        self.recoveries = 0
        self.command_timeouts = 0
        self._armed = False  # safety checks on (after connect)
        self._latched: SafetyStop | None = None
        self._lost = False
        self._floor_error: RobotError | None = None
        self._last_frame_wall = time.monotonic()
        self._last_recovery = -math.inf
        self._expected_mode = OIMode.FULL
        self._mode_grace_until = math.inf
        self._moving = False
        self._last_drive_wall = time.monotonic()
        self._closed = False
        self._docking = False
        self._keep_awake = KeepAwake()
        self._brc_low = False
        #: Raw received bytes while a caller listens (the mode query and the Reset banner of a status).
        self._capture: bytearray | None = None
        #: Packet 35 as the robot answered it before this session's Start (read-only sessions; None: silent).
        self.mode_before: int | None = None
        self._previous_handlers: dict[int, Callable[[int, FrameType | None], object] | int | None] = {}
        self._dead_man: DeadMan | None = None
        if (problem := brc_problem(port, brc)) is not None:
            self.floor.close()
            raise RobotError(problem)
        try:
            self.session = SerialSession(
                port,
                baud,
                self,
                reopen_interval=self.safety.recovery_interval,
                idle_lines=(brc,) if brc is not None else (),
            )
        except BaseException:
            self.floor.close()
            raise
        try:
            if brc is not None:
                self._set_brc(False)  # a port without the line (a pty) says so now, not at the first wake
            self._dead_man = self._start_dead_man()
            self.session.start()
            self._connect()
        except BaseException:
            self._release()
            raise
        _OPEN_ROBOTS.add(self)
        self._install_signal_handlers()

    def _start_dead_man(self) -> DeadMan:
        """The watcher that stops the robot when this process dies or freezes (before any mode command)."""
        fd = self.session.fileno()
        if fd is None:
            raise RobotError(
                f"port {self.port!r} has no file descriptor, so nothing could stop the wheels if this process died: "
                "use a device path, a pty or socket://host:port"
            )
        try:
            return DeadMan(fd, DEAD_MAN_STOP, self._dead_man_died)
        except DeadManError as exc:
            raise RobotError(f"{exc}: refusing to drive without it") from None

    def _dead_man_died(self) -> None:
        """The watcher is gone (killed?): nothing would stop the robot if this process died now; end the run."""
        if self._closed:
            return
        pid = self._dead_man.pid if self._dead_man is not None else "?"
        self._trip(f"the dead man process (pid {pid}) that stops the wheels if this process dies is gone")

    # -- connecting ----------------------------------------------------------------------------------------
    def _send_mode_and_stream(self) -> None:
        """Resync, Start, Full, Stream: the sequence of every recovery (the port is at the stream's rate)."""
        self._mode_grace_until = time.monotonic() + self.safety.mode_grace + 2 * MODE_SETTLE
        self._expected_mode = OIMode.FULL
        self.session.write(RESYNC + codec.start())
        time.sleep(MODE_SETTLE)
        self.session.write(codec.full())
        time.sleep(MODE_SETTLE)
        self.session.write(codec.stream(self.packet_ids))

    def _start_and_stream(self) -> float:
        """Passive and the stream at 115200, switching a robot that talks at ``baud`` first; when it was sent."""
        if self.baud != STREAM_BAUD:
            self.session.set_baud(self.baud)
            self.session.write(RESYNC + codec.start())  # Baud is refused in Off
            time.sleep(MODE_SETTLE)
            self.session.write(codec.baud(STREAM_BAUD))
            time.sleep(BAUD_SETTLE)  # the robot switches once it has the command; nothing is sent meanwhile
            self.session.set_baud(STREAM_BAUD)
        self._expected_mode = OIMode.PASSIVE
        self.session.write(RESYNC + codec.start())
        time.sleep(MODE_SETTLE)
        sent = time.monotonic()
        self.session.write(codec.stream(self.packet_ids))
        return sent

    def _await_frame(self, sent: float, mode: OIMode | None = None) -> RobotSample | None:
        """The first sample received after ``sent`` (in ``mode``, if given) within CONNECT_WAIT; None if none."""
        deadline = sent + CONNECT_WAIT
        with self._cond:
            while True:
                latest = self.latest
                if latest is not None and latest.wall_time > sent and (mode is None or latest.packets[35] == mode):
                    return latest
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return None
                self._cond.wait(remaining)

    def _passive_and_stream(self) -> RobotSample:
        """Start and the stream at 115200 (a silent robot is woken by BRC, once): the first sample in Passive."""
        woke = False
        for _ in range(CONNECT_ATTEMPTS):
            sample = self._await_frame(self._start_and_stream())
            if sample is not None:
                return sample
            if self.brc is not None and not woke:
                woke = True
                self._wake()
        raise self._silence_error(f"no stream from the robot on {self.port} after {CONNECT_ATTEMPTS} tries")

    def _connect(self) -> None:
        if not self.drives:
            self.mode_before = self.query_mode()
            self._passive_and_stream()
            self._queue.clear()
            return
        seen = self._passive_and_stream()
        self._refuse_a_charger(seen.packets)
        for _ in range(CONNECT_ATTEMPTS):
            self._mode_grace_until = time.monotonic() + self.safety.mode_grace + 2 * MODE_SETTLE
            self._expected_mode = OIMode.FULL
            sent = time.monotonic()
            self.session.write(codec.full())
            if self._await_frame(sent, OIMode.FULL) is not None:
                self._queue.clear()  # frames from before Full are not the loop's business
                self._last_frame_wall = time.monotonic()
                self._armed = True
                return
            latest = self.latest
            if latest is None or latest.wall_time <= sent:
                raise self._silence_error(f"the stream from the robot on {self.port} stopped after Full (132)")
            seen = latest
        raise RobotModeError(
            f"the robot on {self.port} stays in {_mode_name(seen.packets[35])} mode after Full (132): take it off "
            "the dock or charger (a long-docked robot refuses Full), release its buttons, or charge the battery"
        )

    def _refuse_a_charger(self, packets: Mapping[int, int]) -> None:
        """On a powered charger: stay in Passive (it charges there) and refuse before anything moves."""
        where = _charger_names(packets[34])
        state = packets[21]
        if not where and state not in CHARGER_STATES:
            return
        with contextlib.suppress(RobotError):
            self.session.write(codec.pause_resume_stream(False))
        raise RobotCharging(
            f"the robot on {self.port} is on a powered charger ({where or 'charging'}; charging state "
            f"{charging_state_name(state)!r}): "
            "antnav does not drive it off its dock or charger cable; take it off the dock or unplug the charger "
            "(`antnav status` shows both)"
        )

    def _wake(self) -> None:
        """Pulse BRC low (1 s, too long to count as a baud-change pulse) and give the robot time to come up."""
        with contextlib.suppress(PortClosed):
            self._set_brc(True)
            time.sleep(WAKE_PULSE)
            self._set_brc(False)
            time.sleep(WAKE_BOOT)

    def _set_brc(self, low: bool) -> None:
        assert self.brc is not None
        self.session.set_line(self.brc, low)
        self._brc_low = low

    def query_mode(self) -> int | None:
        """Packet 35 asked once with Sensors (142), the stream paused; None when the robot does not answer (Off,
        asleep, another rate). For a look at the robot before this session changed its mode."""
        self.session.write(codec.pause_resume_stream(False))
        time.sleep(MODE_SETTLE)  # frames in flight arrive before the answer is listened for
        self._capture = bytearray()
        try:
            self.session.write(codec.sensors(35))
            deadline = time.monotonic() + QUERY_WAIT
            while not self._capture and time.monotonic() < deadline:
                time.sleep(0.005)
            answer = bytes(self._capture)
        finally:
            self._capture = None
        return answer[0] if len(answer) == 1 and answer[0] <= OIMode.FULL else None

    def reset(self) -> str:
        """Reset (7): the robot reboots, prints its banner (a few seconds on a real one) and ends in Off at
        115200; then Passive and the stream again. Returns the banner's text (read-only sessions only)."""
        if self.drives:
            raise RobotError("Reset is for read-only sessions (antnav status --reset): it would end the run")
        self._capture = bytearray()
        try:
            self.session.write(codec.reset())
            start = last_change = time.monotonic()
            seen = 0
            while time.monotonic() - start < RESET_WAIT:
                time.sleep(0.02)
                if len(self._capture) != seen:
                    seen, last_change = len(self._capture), time.monotonic()
                elif seen and time.monotonic() - last_change >= RESET_QUIET:
                    break
            banner = bytes(self._capture)
        finally:
            self._capture = None
        self.baud = DEFAULT_BAUD  # Reset is a power-on: the robot talks 115200 now
        self._passive_and_stream()
        self._queue.clear()
        return banner.decode("ascii", "replace")

    def _silence_error(self, what: str) -> RobotError:
        """Why no frame arrives, from what the port delivered: nothing, text only, or garbage."""
        received = self.session.bytes_received
        garbage = self.parser.bytes_discarded - self.parser.text_bytes
        if received == 0:
            if self.brc is not None:
                wake = f"BRC was pulsed on {self.brc.upper()} and it stayed silent: the cable may not wire BRC"
            else:
                wake = "antnav wakes it itself where the cable wires BRC: pass --brc rts|dtr"
            return RobotNotAnswering(
                f"{what}: nothing received at {self.baud} baud; is it switched on and awake (press Clean once: it "
                f"sleeps after 5 minutes in Passive), the cable seated, the baud right ({self._baud_advice()})? {wake}"
            )
        if garbage > 0.5 * received:
            return WrongBaud(
                f"{what}: {received} bytes received but no valid frame, only garbage: the robot runs at another "
                f"baud rate ({self._baud_advice()}) or this is not a Create 2"
            )
        return RobotNotAnswering(
            f"{what}: the robot sends text but no stream ({received} bytes); power-cycle it or check the cable"
        )

    def _baud_advice(self) -> str:
        if self.baud == STREAM_BAUD:
            return "try --baud 19200: a robot powered off with Clean held 10 s starts at 19200"
        return (
            f"it answered neither at {self.baud} nor after the switch to {STREAM_BAUD}; remove the battery a "
            "moment to bring it back to 115200"
        )

    # -- the reader thread (LinkHandler) -------------------------------------------------------------------
    def on_bytes(self, data: bytes, wall_time: float) -> None:
        if self._capture is not None:
            self._capture += data
        for frame in self.parser.feed(data):
            self._on_frame(frame.values, frame.raw, frame.slot * SLOT_MS / 1000.0, wall_time)

    def _on_frame(self, values: dict[int, int], raw: bytes, robot_time: float, wall_time: float) -> None:
        self._last_frame_wall = wall_time
        if self._lost:
            self._lost = False
        if self._armed:
            self._check_safety(values, wall_time)
        if self.brc is not None and not self._closed:
            self._keep_awake_pulse(robot_time, values[35] == OIMode.PASSIVE)
        try:
            floor = self.floor.update(values, robot_time)
        except RobotError as exc:
            self._floor_failed(exc)
            return
        self._floor_error = None
        sample = RobotSample(
            robot_time=robot_time,
            wall_time=wall_time,
            left_counts=values[43] & 0xFFFF,
            right_counts=values[44] & 0xFFFF,
            floor=floor,
            packets=values,
            frames_good=self.parser.frames_good,
            frames_bad=self.parser.frames_bad,
            raw=raw,
        )
        with self._cond:
            if len(self._queue) == self._queue.maxlen:
                self.samples_dropped += 1
            self._queue.append(sample)
            self.latest = sample
            self._cond.notify_all()

    def _keep_awake_pulse(self, robot_time: float, passive: bool) -> None:
        """In Passive, pulse BRC once a minute of robot time, so the robot never reaches its 5-minute sleep."""
        level = self._keep_awake.update(robot_time, passive)
        if level is not None:
            with contextlib.suppress(RobotError):  # a line that fails was reported when the session opened
                self._set_brc(level)

    def _check_safety(self, values: dict[int, int], wall_time: float) -> None:
        if self._latched is not None:
            return
        bits = values[7]
        if bits & WHEEL_DROPS:
            sides = " and ".join(s for s, m in (("right", 0x04), ("left", 0x08)) if bits & m)
            self._trip(f"wheel drop ({sides}): the robot was lifted or a wheel went over an edge; put it down")
        elif bits & BUMPS and self.safety.stop_on_bump:
            sides = " and ".join(s for s, m in (("right", 0x01), ("left", 0x02)) if bits & m)
            self._trip(f"bumper pressed ({sides}): the robot ran into an obstacle")
        elif values[35] != self._expected_mode and wall_time > self._mode_grace_until:
            self._trip(
                f"the robot left {_mode_name(self._expected_mode)} mode on its own (now {_mode_name(values[35])}): "
                "a button press, the dock, a low battery, or the dead man stopped this process while it was frozen",
                leave_passive=True,
            )
        elif values[34]:
            self._trip(
                f"a charger appeared ({_charger_names(values[34])}): stopped rather than drag it along",
                kind=ChargerConnected,
            )
        elif values[26] > 0 and values[25] < self.safety.low_battery_fraction * values[26]:
            percent = 100.0 * values[25] / values[26]
            reason = f"battery low ({percent:.0f} % of {values[26]} mAh): charge it before driving on"
            self._trip(reason, kind=LowBattery)

    def _trip(self, reason: str, leave_passive: bool = False, kind: type[SafetyStop] = SafetyStop) -> None:
        error = kind(f"safety stop: {reason}; wheels stopped")
        with self.session.lock, contextlib.suppress(RobotError):  # a dead link: the stream watchdog reports it
            self._latched = error
            self._moving = False
            if leave_passive:  # take control back from a cleaning/docking behaviour, stop, hand back
                self._expected_mode = OIMode.PASSIVE
                self.session.write(codec.full() + codec.drive_direct(left=0, right=0) + codec.start())
            else:
                self.session.write(codec.drive_direct(left=0, right=0))
        self._push(error)

    def _floor_failed(self, error: RobotError) -> None:
        self._stop_quietly()  # blind to the boundary: do not drive on
        if self._floor_error is None:
            self._push(error)
        self._floor_error = error

    def _push(self, error: RobotError) -> None:
        with self._cond:
            self._queue.append(error)
            self._cond.notify_all()

    def on_idle(self, wall_time: float) -> None:
        if self._dead_man is not None:
            self._dead_man.beat()
        if not self._armed:
            return
        silent = wall_time - self._last_frame_wall
        if silent > self.safety.stream_timeout:
            if not self._lost:
                with self.session.lock:
                    self._lost = True
                    self._stop_quietly()
                self._last_recovery = wall_time  # a hiccup of the laptop is not worth a mode change yet
                self._push(RobotTimeout(f"no valid frame from the robot for {silent * 1000:.0f} ms: wheels stopped"))
            if wall_time - self._last_recovery >= self.safety.recovery_interval and self.session.is_open:
                self._last_recovery = wall_time
                self.recoveries += 1
                with contextlib.suppress(RobotError):  # the port failed: the session reopens it
                    self._send_mode_and_stream()
        timeout = self.safety.command_timeout
        if self._moving and timeout is not None and wall_time - self._last_drive_wall > timeout:
            self.command_timeouts += 1
            self._stop_quietly()

    def on_disconnect(self, error: Exception) -> None:
        self._last_recovery = -math.inf  # recover as soon as the port is back
        if self._dead_man is not None:
            with contextlib.suppress(DeadManError):  # a dead watcher has been reported by its monitor
                self._dead_man.forget_port()

    def on_reconnect(self) -> None:
        fd = self.session.fileno()
        if self._dead_man is not None and fd is not None:
            with contextlib.suppress(DeadManError):
                self._dead_man.use_port(fd)
        now = time.monotonic()
        for frame in self.parser.flush():  # bytes of the old connection are not the start of new frames
            self._on_frame(frame.values, frame.raw, frame.slot * SLOT_MS / 1000.0, now)
        with contextlib.suppress(RobotError):
            self._send_mode_and_stream()

    # -- the Robot protocol -------------------------------------------------------------------------------
    def next_sample(self, timeout: float) -> RobotSample:
        deadline = time.monotonic() + timeout
        with self._cond:
            while not self._queue:
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    raise self._timeout_error(timeout)
                self._cond.wait(remaining)
            item = self._queue.popleft()
        if isinstance(item, RobotError):
            raise item
        return item

    def _timeout_error(self, timeout: float) -> RobotError:
        if self.session.last_handler_error is not None:
            error, self.session.last_handler_error = self.session.last_handler_error, None
            return RobotError(f"driver bug on the reader thread: {type(error).__name__}: {error}")
        if not self.session.is_open:
            return RobotTimeout(f"no sensor frame for {timeout:.2f} s: the port {self.port} is closed; reconnecting")
        return RobotTimeout(f"no sensor frame for {timeout:.2f} s from {self.port}; recovering (power? cable?)")

    def drive(self, v: float, omega: float) -> None:
        if not self.drives or self._docking:
            why = "it is docking (Seek Dock)" if self._docking else "this session is read-only (drive=False)"
            raise RobotError(f"drive({v}, {omega}) refused: {why}")
        if not (math.isfinite(v) and math.isfinite(omega)):
            self.stop()
            raise ValueError(f"drive(v, omega) needs finite numbers, got ({v}, {omega}); wheels stopped")
        left, right = self.command_model.drive_direct_mm(v, omega)
        with self.session.lock:  # a watchdog stop cannot fall between this check and this command
            if self._latched is not None:
                self._stop_quietly()
                raise SafetyStop(str(self._latched))
            if self._lost:  # next_sample reports the loss; a command racing with it must not end a run
                self._stop_quietly()
                return
            try:
                self.session.write(codec.drive_direct(left=left, right=right), drain=False)
            except PortClosed:
                return  # the reader saw the port fail too: next_sample reports it
            self._last_drive_wall = time.monotonic()
            self._moving = left != 0 or right != 0

    def stop(self) -> None:
        """Stop the wheels now (best effort: a dead link cannot be stopped and must not mask an error)."""
        self._stop_quietly()

    def _stop_quietly(self) -> None:
        self._moving = False
        with contextlib.suppress(RobotError):
            self.session.write(codec.drive_direct(left=0, right=0))

    def seek_dock(self) -> None:
        """Hand the robot over to its own docking behaviour (Seek Dock, 143; it enters Passive and drives onto
        its home base once it sees the dock's beams). The wheels are stopped first; from then on the driver's
        safety checks are off (the robot's own behaviour has its bumpers and cliff sensors), drive() is
        refused, and close() lets the behaviour go on instead of sending Start."""
        with self.session.lock:
            self._armed = False
            self._docking = True
            self._moving = False
            self._expected_mode = OIMode.PASSIVE
            self.session.write(codec.drive_direct(left=0, right=0) + codec.seek_dock())

    def rearm(self) -> None:
        """Clear a latched safety stop once its cause is gone: Full mode again, driving allowed."""
        if self._latched is None or self._docking:
            return
        self._send_mode_and_stream()
        self._latched = None

    @property
    def frames_good(self) -> int:
        return self.parser.frames_good

    @property
    def frames_bad(self) -> int:
        return self.parser.frames_bad

    # -- shutdown ------------------------------------------------------------------------------------------
    def close(self) -> None:
        """Stop the wheels, pause the stream, leave the robot in Passive, release the port (idempotent)."""
        if self._closed:
            return
        self._closed = True
        self._armed = False
        _OPEN_ROBOTS.discard(self)
        self._restore_signal_handlers()
        try:
            if self._brc_low:
                self._set_brc(False)
            if self._docking:  # a stop or Start would end the docking behaviour
                self.session.write(codec.pause_resume_stream(False))
            else:
                self._stop_and_confirm()
                self.session.write(codec.pause_resume_stream(False) + codec.start())
        except RobotError:
            pass
        self._release()

    def _stop_and_confirm(self) -> None:
        """Send the stop and wait briefly for a frame that shows requested velocities 0; resend once if not."""
        for _ in range(2):
            sent = time.monotonic()
            self.session.write(codec.drive_direct(left=0, right=0))
            deadline = sent + STOP_CONFIRM_WAIT
            with self._cond:
                while time.monotonic() < deadline:
                    latest = self.latest
                    fresh = latest is not None and latest.wall_time > sent + 0.02
                    if fresh and latest.packets[41] == 0 and latest.packets[42] == 0:
                        return
                    self._cond.wait(deadline - time.monotonic())

    def _release(self) -> None:
        if self._dead_man is not None:
            self._dead_man.disarm()  # before the port closes: the watcher lets go of its copy
        self.session.close()
        self.floor.close()

    def __enter__(self) -> Create2:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()

    def _install_signal_handlers(self) -> None:
        if threading.current_thread() is not threading.main_thread():
            return
        for signum in TERMINATION_SIGNALS:
            self._previous_handlers[signum] = signal.signal(signum, _signal_to_exit)

    def _restore_signal_handlers(self) -> None:
        if not self._previous_handlers or threading.current_thread() is not threading.main_thread():
            return
        for signum, previous in self._previous_handlers.items():
            if signal.getsignal(signum) is _signal_to_exit and previous is not None:
                signal.signal(signum, previous)
        self._previous_handlers.clear()


def _charger_names(sources: int) -> str:
    """The charging sources of packet 34, as words ('' for none)."""
    names = [name for bit, name in ((HOME_BASE, "home base"), (INTERNAL_CHARGER, "internal charger")) if sources & bit]
    return " and ".join(names)


def _mode_name(value: int) -> str:
    try:
        return OIMode(value).name.capitalize()
    except ValueError:
        return f"unknown ({value})"


def _signal_to_exit(signum: int, frame: FrameType | None) -> None:
    """SIGTERM, SIGHUP or SIGQUIT while a Create2 is open: unwind like Ctrl-C, so ``with`` and ``finally``
    stop the wheels."""
    raise SystemExit(128 + signum)
