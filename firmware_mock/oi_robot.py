"""The Create 2 Open Interface as a sans-I/O state machine, with the simulated world behind it.

``feed(bytes, robot_time)`` consumes command bytes and returns the bytes the robot answers with;
``tick(robot_time)`` ends one 15 ms slot of robot time: the world moves, the sensors are sampled, Safe
mode's safety rules are applied and, when a stream is active, one stream frame is returned. No ports,
threads or clocks here: the server (firmware_mock.server) wraps it, tests step it directly.

Behaviour follows the Create 2 OI specification (2016). Where the spec is silent the choice is written
down here so a client author can rely on it:

- Off listens only for Start (128) and Reset (7); every other byte is dropped.
- Unknown opcodes are dropped byte by byte. A known command waits for all its data bytes, so an
  unfinished command swallows whatever follows as data (spec p.8), including opcodes.
- Packet ids the spec does not define (it defines 0-6, 7-58, 100, 101, 106 and 107; not 102-105 nor
  anything else): Sensors (142) with such an id sends nothing; Query List (149) and Stream (148) skip
  such ids and serve the rest. A stream whose list ends up empty (also [148][0]) is stopped.
- Entering Passive (Start, the cleaning and dock commands, Power, a Safe-mode safety stop) or Off (Stop,
  Reset) stops the wheels and zeroes the requested velocities (39-42). Cleaning commands do not clean.
- Safe mode's cliff rule applies while moving forward (v > 0), or backward (v < 0) on a radius shorter
  than the robot's; turning in place is neither.
- Requested velocity and radius (39/40) echo the last Drive (137); requested right/left velocities
  (41/42) echo the last Drive Direct (145), as the spec words them. Drive PWM (146) changes neither.
- Wheel speeds are not quantised to the real controller's 28.5 mm/s steps.
- Distance (19) and angle (20) are computed from the encoders, reset when sent, and correct (the banner
  reports firmware 3.4.1, after both fixes listed in appendix B).
- Baud (129) sets :attr:`OIRobot.baud` at once (the spec's 100 ms settling time is not modelled); the
  transport decides what a mismatch looks like. The robot powers on at :attr:`FirmwareConfig.baud`
  (115200, or 19200 as after holding Clean 10 s at power-off) and Reset goes back to 115200 ("as if you
  had removed and reinserted the battery"). Three BRC pulses of 50-500 ms, the first at least 2 s after
  power-on while the OI is still Off, switch it to 19200 (spec p.4, method 2).
- Sleep (p.4, p.7): in Passive the robot sleeps after 5 minutes (robot time) without activity, unless a
  powered charger is present (a docked robot does not sleep). Activity is a mode command (Start, Safe,
  Full, the cleaning and dock commands) or a BRC pulse (its falling edge); sensor requests, streams and
  the actuator commands Passive ignores are not (users report a streaming robot falling asleep). Asleep
  the OI hears nothing, sends nothing, stops its stream and is Off; a BRC falling edge wakes it in Off
  (send Start again), with its baud rate kept. :meth:`OIRobot.set_brc` is the pin: the server drives it
  from a control line of an RFC 2217 client (a pty has no modem lines the other side could see).
- Charging (firmware_mock.power): in Passive on a powered charger the battery charges through
  Reconditioning, Full and Trickle Charging to Waiting; never in Safe or Full. Packet 34 has the charging
  sources: :attr:`OIRobot.charging_sources` (an internal charger plugged in, set by tests and the mock's
  options) and the home base while the robot stands on its contacts (firmware_mock.dock).
- Seek Dock (143) enters Passive and drives the robot onto its home base (:attr:`FirmwareConfig.home_base`)
  by itself, on the truth (a real robot follows the dock's beams); without a home base it stays put. Any
  mode command ends the behaviour.
- Not modelled: charging text, the boot delay after Reset and waking, LEDs, the clock and schedule (their
  commands are consumed and ignored).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

from antnav.driver.odometry import encoder_delta
from antnav.driver.oi.codec import encode_packets, encode_stream_frame, expand_packet_ids
from antnav.driver.oi.spec import (
    BAUD_RATES,
    DEFAULT_BAUD,
    FIXED_DATA_BYTES,
    GROUPS,
    HOME_BASE,
    PACKETS,
    PASSIVE_SLEEP_AFTER,
    STREAM_PERIOD,
    ChargingState,
    OIMode,
    Opcode,
)
from antnav.driver.robot_model import CREATE2, RobotModel
from antnav.firmware_mock.dock import in_contact, seek_command
from antnav.firmware_mock.power import BatteryConfig, charging
from antnav.firmware_mock.sensors import CliffReading, CliffSensors
from antnav.firmware_mock.world import World

FIRMWARE_VERSION = "r3_robot/tags/release-3.4.1"
#: Printed after Reset (7). ASCII, CR LF line ends, like the robot's own boot text.
BOOT_BANNER = (
    "\r\nbl-start\r\n"
    "antnav firmware_mock: simulated iRobot Create 2\r\n"
    f"{FIRMWARE_VERSION}:mock CLEAN\r\n"
    "battery-current-zero 256\r\n"
    "2016-08-10-mock\r\n"
).encode("ascii")

#: BRC baud-change pulses (spec p.4, method 2): three of this length, from this long after power-on.
BAUD_PULSE = (0.05, 0.5)
BAUD_PULSES_AFTER = 2.0
BAUD_PULSE_COUNT = 3
BAUD_PULSE_RATE = 19200
#: The world is always integrated in steps of this many seconds, so that observers at 20 ms or 50 ms
#: and stream slots at 15 ms never change how it is integrated (bit-identical runs whatever is observed).
SUBSTEP = 0.005
_STREAM_OPS = (Opcode.STREAM, Opcode.QUERY_LIST)
_ACTUATOR_OPS = frozenset(
    {
        Opcode.DRIVE,
        Opcode.DRIVE_DIRECT,
        Opcode.DRIVE_PWM,
        Opcode.MOTORS,
        Opcode.PWM_MOTORS,
        Opcode.LEDS,
        Opcode.SCHEDULING_LEDS,
        Opcode.DIGIT_LEDS_RAW,
        Opcode.DIGIT_LEDS_ASCII,
        Opcode.PLAY,
    }
)
_TO_PASSIVE_OPS = frozenset({Opcode.START, Opcode.POWER, Opcode.SPOT, Opcode.CLEAN, Opcode.MAX})
_OPCODES = frozenset(int(op) for op in Opcode)
#: Bits of packet 7.
BUMP_RIGHT, BUMP_LEFT, WHEEL_DROP_RIGHT, WHEEL_DROP_LEFT = 1, 2, 4, 8
STRAIGHT_RADII = (32767, -32768)
BUTTON_HOLD = 1.0 / 6.0  # s, buttons pushed by opcode 165 release after 1/6 s (spec p.17)


@dataclass(frozen=True)
class FirmwareConfig:
    """How the simulated robot is set up before it powers on (see the module text)."""

    #: The rate the OI talks at after power-on: 115200, or 19200 as after holding Clean 10 s at power-off.
    baud: int = DEFAULT_BAUD
    #: Where the robot stands when docked (x, y, theta in the map frame; facing the dock); None: no dock.
    home_base: tuple[float, float, float] | None = None
    #: Packet 34 bits of chargers present and powered from the start (1: the internal charger's plug).
    charging_sources: int = 0
    #: Passive sleeps after this many robot seconds without activity.
    sleep_after: float = PASSIVE_SLEEP_AFTER

    def __post_init__(self) -> None:
        if self.baud not in BAUD_RATES:
            raise ValueError(f"baud {self.baud} is not an OI rate ({', '.join(map(str, BAUD_RATES))})")
        if not 0 <= self.charging_sources <= 3:
            raise ValueError(f"charging sources {self.charging_sources} must be bits of packet 34 (0-3)")


@dataclass
class _Song:
    notes: bytes  # [note, duration] pairs

    @property
    def duration(self) -> float:
        return sum(self.notes[1::2]) / 64.0


class OIRobot:
    """One simulated Create 2 behind its Open Interface (see the module text for the exact behaviour)."""

    def __init__(
        self,
        world: World,
        cliff_sensors: CliffSensors,
        battery: BatteryConfig | None = None,
        model: RobotModel = CREATE2,
        firmware: FirmwareConfig | None = None,
    ) -> None:
        self.world = world
        self.cliff_sensors = cliff_sensors
        self.battery = battery or BatteryConfig()
        self.model = model
        self.firmware = firmware or FirmwareConfig()
        self.charge_mah = self.battery.initial_charge_mah
        #: Set by tests and fault injection: bits of packet 7 (bumps 0-1, wheel drops 2-3).
        self.bumps_and_drops = 0
        #: Powered chargers other than the home base (packet 34 bits; 1 internal charger). Set by tests too.
        self.charging_sources = self.firmware.charging_sources
        #: The BRC pin is held low (see :meth:`set_brc`); True while the OI sleeps.
        self.brc_low = False
        self.asleep = False
        #: Seek Dock's behaviour is driving the robot onto its home base.
        self.seeking_dock = False
        self._substeps = 0
        self._command_time = 0.0
        self._observers: list[tuple[int, Callable[[float], None]]] = []
        self._reset_state(self.firmware.baud)
        self.cliff: CliffReading = cliff_sensors.read(world)
        self._last_counts = world.encoder_counts
        self._distance_mm = 0.0
        self._angle_deg = 0.0

    # -- public state ------------------------------------------------------------------------------
    @property
    def robot_time(self) -> float:
        return self._substeps * SUBSTEP

    @property
    def wheel_speeds(self) -> tuple[float, float]:
        """(left, right) wheel speeds in m/s the motors are driven at now (0 after a stop or in Passive)."""
        return self._wheels

    @property
    def streaming(self) -> bool:
        """True while stream frames go out every slot."""
        return bool(self.stream_ids) and not self.stream_paused and self.mode != OIMode.OFF

    @property
    def sources_present(self) -> int:
        """Packet 34: the powered charging sources, the home base while the robot stands on its contacts."""
        home = self.firmware.home_base
        docked = home is not None and in_contact(self.world.pose, home)
        return (self.charging_sources | (HOME_BASE if docked else 0)) & 0x03

    @property
    def charging_state(self) -> int:
        """Packet 21."""
        return int(self._charging()[0])

    def set_brc(self, low: bool, robot_time: float | None = None) -> None:
        """The BRC pin (Mini-DIN pin 5) goes low or high at ``robot_time`` (default: the last tick).

        A falling edge wakes a sleeping robot and restarts Passive's sleep timer; pulses of 50-500 ms
        change the baud rate as the spec's method 2 says (see the module text).
        """
        if low == self.brc_low:
            return
        t = self.robot_time if robot_time is None else max(robot_time, self.robot_time)
        self.brc_low = low
        if low:
            self._brc_fell_at = t
            self._idle_since = t
            if self.asleep:
                self.asleep = False
                self._powered_at = t  # waking up is a power-on for the baud-pulse rule
            return
        width = t - self._brc_fell_at
        started = self._brc_fell_at - self._powered_at
        valid = self.mode == OIMode.OFF and started >= BAUD_PULSES_AFTER and BAUD_PULSE[0] <= width <= BAUD_PULSE[1]
        self._baud_pulses = self._baud_pulses + 1 if valid else 0
        if self._baud_pulses == BAUD_PULSE_COUNT:
            self.baud = BAUD_PULSE_RATE
            self._baud_pulses = 0

    def add_observer(self, period: float, callback: Callable[[float], None]) -> None:
        """Call ``callback(robot_time)`` every ``period`` s of robot time, with the world exactly there."""
        steps = round(period / SUBSTEP)
        if steps < 1 or not math.isclose(steps * SUBSTEP, period, rel_tol=1e-9):
            raise ValueError(f"observer period {period} s must be a multiple of {SUBSTEP * 1000:.0f} ms")
        self._observers.append((steps, callback))

    def drop_to_passive(self) -> None:
        """An unrequested drop to Passive (dock, low battery): the wheels stop, streams go on."""
        if self.mode != OIMode.OFF:
            self._enter(OIMode.PASSIVE)

    def values(self) -> dict[int, int]:
        """Every single packet's current value (7-58), as the robot would send it now."""
        b = self.battery
        left, right = self._wheels
        left_current = self._wheel_current(left)
        right_current = self._wheel_current(right)
        main_current, side_current = self._brush_currents()
        soc = self.charge_mah / b.capacity_mah
        current = self._battery_current()
        voltage = b.empty_voltage_mv + (b.full_voltage_mv - b.empty_voltage_mv) * soc + 0.1 * current
        v, omega = self.model.body_velocity(left, right)
        progressing = not self.world.lifted and v > 0.0 and abs(omega) * 0.5 * self.model.wheel_base < 0.5 * v
        enc_left, enc_right = self.world.encoder_counts
        out = dict.fromkeys(PACKETS, 0)
        out.update(
            {
                7: self.bumps_and_drops & 0x0F,
                9: int(self.cliff.cliffs[0]),
                10: int(self.cliff.cliffs[1]),
                11: int(self.cliff.cliffs[2]),
                12: int(self.cliff.cliffs[3]),
                18: self._buttons,
                19: _saturate16(self._distance_mm),
                20: _saturate16(self._angle_deg),
                21: self.charging_state,
                22: round(min(max(voltage, 0.0), 65535.0)),
                23: round(current),
                24: round(self._battery_temperature()),
                25: round(self.charge_mah),
                26: round(b.capacity_mah),
                28: self.cliff.signals[0],
                29: self.cliff.signals[1],
                30: self.cliff.signals[2],
                31: self.cliff.signals[3],
                34: self.sources_present,
                35: int(self.mode),
                36: self.song_number,
                37: int(self._song_end > self.robot_time),
                38: len(self.stream_ids),
                39: self.requested_velocity,
                40: self.requested_radius,
                41: self.requested_right,
                42: self.requested_left,
                43: enc_left,
                44: enc_right,
                54: round(left_current),
                55: round(right_current),
                56: round(main_current),
                57: round(side_current),
                58: int(progressing),
            }
        )
        return out

    # -- bytes in ----------------------------------------------------------------------------------
    def feed(self, data: bytes, robot_time: float | None = None) -> bytes:
        """Consume command bytes received at ``robot_time``; return the robot's immediate answer.

        The world is only moved by :meth:`tick`; ``robot_time`` (default: the last tick) starts the
        timers a command sets (a song's end, a pushed button's release), so they are exact within a slot.
        """
        self._command_time = self.robot_time if robot_time is None else max(robot_time, self.robot_time)
        if self.asleep:
            return b""  # the UART sleeps too: nothing is heard, not even Reset
        out = bytearray()
        for byte in data:
            if not self._pending:
                if self.mode == OIMode.OFF and byte not in (Opcode.START, Opcode.RESET):
                    continue  # Off listens only for Start (and Reset, which is always available)
                if byte not in _OPCODES:
                    continue
            self._pending.append(byte)
            needed = _command_length(self._pending)
            if needed is not None and len(self._pending) >= needed:
                command = bytes(self._pending)
                self._pending.clear()
                out += self._execute(Opcode(command[0]), command[1:])
        return bytes(out)

    @property
    def waiting_for_data(self) -> bool:
        """True while a command is missing data bytes (everything that arrives now is its data)."""
        return bool(self._pending)

    # -- time --------------------------------------------------------------------------------------
    def tick(self, robot_time: float) -> bytes:
        """End the slot at ``robot_time``: move the world, sample sensors, apply safety; return a frame."""
        target = round(robot_time / SUBSTEP)
        while self._substeps < target:
            self.world.advance(SUBSTEP)
            self._substeps += 1
            for steps, callback in self._observers:
                if self._substeps % steps == 0:
                    callback(self.robot_time)
        self._sample()
        self._apply_safety()
        self._seek_dock_step()
        self._maybe_sleep()
        if self._buttons and self.robot_time >= self._buttons_until:
            self._buttons = 0
        if not self.streaming:
            return b""
        values = self.values()
        frame = encode_stream_frame(self.stream_ids, values)
        self._consume_incremental(self.stream_ids)
        return frame

    # -- internals ---------------------------------------------------------------------------------
    def _reset_state(self, baud: int = DEFAULT_BAUD) -> None:
        """Power-on state (also what Reset gives, at 115200)."""
        self.mode = OIMode.OFF
        self.baud = baud
        self._powered_at = self.robot_time
        self._idle_since = self.robot_time
        self._brc_fell_at = self.robot_time
        self._baud_pulses = 0
        self.seeking_dock = False
        self._pending = bytearray()
        self.stream_ids: list[int] = []
        self.stream_paused = False
        self.songs: dict[int, _Song] = {}
        self.song_number = 0
        self._song_end = 0.0
        self._buttons = 0
        self._buttons_until = 0.0
        self._motor_bits = 0
        self._stop_wheels()

    def _stop_wheels(self) -> None:
        self._wheels = (0.0, 0.0)
        self.requested_velocity = 0
        self.requested_radius = 0
        self.requested_right = 0
        self.requested_left = 0
        self._motor_bits = 0
        self.world.set_command(0.0, 0.0)

    def _set_wheels(self, left: float, right: float) -> None:
        self._wheels = (left, right)
        self.world.set_command(*self.model.body_velocity(left, right))

    def _enter(self, mode: OIMode) -> None:
        """A mode change (a command, or a safety trip): it ends Seek Dock and restarts the sleep timer."""
        if mode in (OIMode.OFF, OIMode.PASSIVE):
            self._stop_wheels()
        self.mode = mode
        self.seeking_dock = False
        self._idle_since = max(self._command_time, self.robot_time)

    def _battery_temperature(self) -> float:
        return self.battery.temperature_c + 5.0 * (1.0 - self.charge_mah / self.battery.capacity_mah)

    def _charging(self) -> tuple[ChargingState, float | None]:
        passive = self.mode == OIMode.PASSIVE and not self.asleep
        return charging(self.battery, self.charge_mah, self._battery_temperature(), passive, bool(self.sources_present))

    def _battery_current(self) -> float:
        """Battery current in mA: + charging (Passive on a powered charger), - discharging."""
        b = self.battery
        _, charge_current = self._charging()
        if charge_current is not None:
            return charge_current
        if self.asleep:
            return -b.sleep_current_ma
        wheels = sum(self._wheel_current(w) for w in self._wheels)
        return -(b.idle_current_ma + wheels + sum(self._brush_currents()))

    def _brush_currents(self) -> tuple[float, float]:
        """(main, side) brush motor currents in mA, from the Motors (138) / PWM Motors (144) bits."""
        b = self.battery
        main = b.main_brush_current_ma if self._motor_bits & 0b100 else 0.0
        side = b.side_brush_current_ma if self._motor_bits & 0b001 else 0.0
        return main, side

    def _wheel_current(self, speed: float) -> float:
        if speed == 0.0:
            return 0.0
        b = self.battery
        return b.wheel_current_base_ma + b.wheel_current_full_ma * abs(speed) / self.model.max_wheel_speed

    def _sample(self) -> None:
        """The robot's 15 ms sensor update."""
        self.cliff = self.cliff_sensors.read(self.world)
        counts = self.world.encoder_counts
        d_left = encoder_delta(self._last_counts[0], counts[0]) * self.model.metres_per_count
        d_right = encoder_delta(self._last_counts[1], counts[1]) * self.model.metres_per_count
        self._last_counts = counts
        self._distance_mm += 500.0 * (d_left + d_right)
        self._angle_deg += math.degrees((d_right - d_left) / self.model.wheel_base)
        charge = self.charge_mah + self._battery_current() * STREAM_PERIOD / 3600.0
        self.charge_mah = min(max(charge, 0.0), self.battery.capacity_mah)

    def _apply_safety(self) -> None:
        """Safe mode: stop and revert to Passive on a cliff while moving forward, a wheel drop or a charger."""
        if self.mode != OIMode.SAFE:
            return
        wheel_drop = bool(self.bumps_and_drops & (WHEEL_DROP_LEFT | WHEEL_DROP_RIGHT))
        cliff = any(self.cliff.cliffs) and self._cliff_rule_applies()
        if wheel_drop or cliff or self.charging_sources:
            self._enter(OIMode.PASSIVE)

    def _seek_dock_step(self) -> None:
        """Seek Dock's behaviour for the next slot: towards the home base, stopped on its contacts."""
        home = self.firmware.home_base
        if not self.seeking_dock or home is None or self.mode != OIMode.PASSIVE:
            return
        command = seek_command(self.world.pose, home)
        if command is None:
            self._stop_wheels()
            self.seeking_dock = False
            return
        self._set_wheels(*self.model.wheel_speeds(*command))

    def _maybe_sleep(self) -> None:
        """Passive sleeps after :attr:`FirmwareConfig.sleep_after` without activity, off the charger."""
        if self.mode != OIMode.PASSIVE or self.sources_present:
            return
        if self.robot_time - self._idle_since >= self.firmware.sleep_after:
            self._stop_wheels()
            self.stream_ids = []
            self.stream_paused = False
            self._pending.clear()
            self.mode = OIMode.OFF
            self.seeking_dock = False
            self.asleep = True

    def _cliff_rule_applies(self) -> bool:
        v, omega = self.model.body_velocity(*self._wheels)
        if v > 0.0:
            return True
        if v < 0.0:
            return omega != 0.0 and abs(v / omega) < 0.5 * self.model.body_diameter
        return False

    def _consume_incremental(self, packet_ids: list[int]) -> None:
        """Distance and angle count "since last requested": reset them once they were sent."""
        members = expand_packet_ids(packet_ids)
        if 19 in members:
            self._distance_mm = 0.0
        if 20 in members:
            self._angle_deg = 0.0

    def _execute(self, op: Opcode, data: bytes) -> bytes:
        if op == Opcode.RESET:
            self._reset_state()
            return BOOT_BANNER
        if self.mode == OIMode.OFF:
            if op == Opcode.START:
                self._enter(OIMode.PASSIVE)
            return b""
        if op in _ACTUATOR_OPS and self.mode == OIMode.PASSIVE:
            return b""  # Passive ignores actuator commands silently
        handler = _HANDLERS.get(op)
        return handler(self, data) if handler else b""

    def _to_passive(self, data: bytes) -> bytes:
        self._enter(OIMode.PASSIVE)
        return b""

    def _seek_dock(self, data: bytes) -> bytes:
        self._enter(OIMode.PASSIVE)
        self.seeking_dock = self.firmware.home_base is not None
        return b""

    def _safe(self, data: bytes) -> bytes:
        self._enter(OIMode.SAFE)
        return b""

    def _full(self, data: bytes) -> bytes:
        self._enter(OIMode.FULL)
        return b""

    def _stop(self, data: bytes) -> bytes:
        self.stream_ids = []
        self.stream_paused = False
        self._enter(OIMode.OFF)
        return b""

    def _baud(self, data: bytes) -> bytes:
        if data[0] < len(BAUD_RATES):
            self.baud = BAUD_RATES[data[0]]
        return b""

    def _drive(self, data: bytes) -> bytes:
        velocity = _clamp(_int16(data[0:2]), 500)
        radius = _int16(data[2:4])
        self.requested_velocity = velocity
        self.requested_radius = radius
        self._set_wheels(*drive_wheel_speeds(velocity, radius, self.model))
        return b""

    def _drive_direct(self, data: bytes) -> bytes:
        right = _clamp(_int16(data[0:2]), 500)
        left = _clamp(_int16(data[2:4]), 500)
        self.requested_right = right
        self.requested_left = left
        self._set_wheels(left / 1000.0, right / 1000.0)
        return b""

    def _drive_pwm(self, data: bytes) -> bytes:
        right = _clamp(_int16(data[0:2]), 255)
        left = _clamp(_int16(data[2:4]), 255)
        top = self.model.max_wheel_speed
        self._set_wheels(top * left / 255.0, top * right / 255.0)
        return b""

    def _motors(self, data: bytes) -> bytes:
        self._motor_bits = data[0] & 0b111
        return b""

    def _pwm_motors(self, data: bytes) -> bytes:
        main, side, vacuum = (int.from_bytes(data[i : i + 1], "big", signed=True) for i in range(3))
        self._motor_bits = (0b100 if main else 0) | (0b010 if vacuum else 0) | (0b001 if side else 0)
        return b""

    def _song(self, data: bytes) -> bytes:
        number = data[0]
        if number <= 4 and 1 <= data[1] <= 16:
            self.songs[number] = _Song(bytes(data[2:]))
        return b""

    def _play(self, data: bytes) -> bytes:
        song = self.songs.get(data[0])
        if song is not None:
            self.song_number = data[0]
            self._song_end = self._command_time + song.duration
        return b""

    def _buttons_cmd(self, data: bytes) -> bytes:
        self._buttons = data[0]
        self._buttons_until = self._command_time + BUTTON_HOLD
        return b""

    def _sensors(self, data: bytes) -> bytes:
        packet_id = data[0]
        if not _defined(packet_id):
            return b""
        return self._respond([packet_id])

    def _query_list(self, data: bytes) -> bytes:
        return self._respond([pid for pid in data[1:] if _defined(pid)])

    def _respond(self, packet_ids: list[int]) -> bytes:
        values = self.values()
        out = b"".join(encode_packets(pid, values) for pid in packet_ids)
        self._consume_incremental(packet_ids)
        return out

    def _stream(self, data: bytes) -> bytes:
        self.stream_ids = [pid for pid in data[1:] if _defined(pid)]
        self.stream_paused = False
        return b""

    def _pause_resume(self, data: bytes) -> bytes:
        if data[0] in (0, 1):
            self.stream_paused = data[0] == 0
        return b""


def _ignore(robot: OIRobot, data: bytes) -> bytes:
    """Commands the mock accepts (their data bytes are consumed) but does not model: LEDs, schedule, clock."""
    return b""


_HANDLERS: dict[Opcode, Callable[[OIRobot, bytes], bytes]] = {
    **dict.fromkeys(_TO_PASSIVE_OPS, OIRobot._to_passive),
    Opcode.SEEK_DOCK: OIRobot._seek_dock,
    Opcode.CONTROL: OIRobot._safe,
    Opcode.SAFE: OIRobot._safe,
    Opcode.FULL: OIRobot._full,
    Opcode.STOP: OIRobot._stop,
    Opcode.BAUD: OIRobot._baud,
    Opcode.DRIVE: OIRobot._drive,
    Opcode.DRIVE_DIRECT: OIRobot._drive_direct,
    Opcode.DRIVE_PWM: OIRobot._drive_pwm,
    Opcode.MOTORS: OIRobot._motors,
    Opcode.PWM_MOTORS: OIRobot._pwm_motors,
    Opcode.SONG: OIRobot._song,
    Opcode.PLAY: OIRobot._play,
    Opcode.BUTTONS: OIRobot._buttons_cmd,
    Opcode.SENSORS: OIRobot._sensors,
    Opcode.QUERY_LIST: OIRobot._query_list,
    Opcode.STREAM: OIRobot._stream,
    Opcode.PAUSE_RESUME_STREAM: OIRobot._pause_resume,
    **dict.fromkeys(
        (
            Opcode.LEDS,
            Opcode.SCHEDULING_LEDS,
            Opcode.DIGIT_LEDS_RAW,
            Opcode.DIGIT_LEDS_ASCII,
            Opcode.SCHEDULE,
            Opcode.SET_DAY_TIME,
        ),
        _ignore,
    ),
}


def drive_wheel_speeds(velocity_mm_s: int, radius_mm: int, model: RobotModel = CREATE2) -> tuple[float, float]:
    """(left, right) wheel speeds in m/s for Drive (137): average velocity and turn radius in mm.

    Special radii: 32767/-32768 straight, +1 turn in place counter-clockwise, -1 clockwise; a radius of
    0 is taken as +1. Other radii are clamped to +-2000 mm. When the outer wheel would exceed the wheel
    speed limit both wheels are slowed together, so the radius is kept and the speed is not.
    """
    v = velocity_mm_s / 1000.0
    if radius_mm in STRAIGHT_RADII:
        return v, v
    if radius_mm in (0, 1):
        return -v, v
    if radius_mm == -1:
        return v, -v
    r = max(-2000, min(2000, radius_mm)) / 1000.0
    half = 0.5 * model.wheel_base
    left, right = v * (r - half) / r, v * (r + half) / r
    fastest = max(abs(left), abs(right))
    if fastest > model.max_wheel_speed:
        scale = model.max_wheel_speed / fastest
        left, right = left * scale, right * scale
    return left, right


def _command_length(command: bytearray) -> int | None:
    """Total length (opcode included) of the command begun in ``command``; None while not yet known."""
    op = command[0]
    if op in _STREAM_OPS:
        return None if len(command) < 2 else 2 + command[1]
    if op == Opcode.SONG:
        return None if len(command) < 3 else 3 + 2 * command[2]
    return 1 + FIXED_DATA_BYTES[Opcode(op)]


def _defined(packet_id: int) -> bool:
    return packet_id in PACKETS or packet_id in GROUPS


def _int16(data: bytes) -> int:
    return int.from_bytes(data, "big", signed=True)


def _clamp(value: int, limit: int) -> int:
    return max(-limit, min(limit, value))


def _saturate16(value: float) -> int:
    return max(-32768, min(32767, int(value)))
