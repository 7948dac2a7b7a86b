"""`antnav mock`: a simulated Create 2 speaking the Open Interface on a pty or a loopback TCP port.

The first line on stdout is the port to open (``port: /dev/pts/7``, ``port: socket://127.0.0.1:PORT`` or
``port: rfc2217://127.0.0.1:PORT``), so scripts can read it and start a driver; the mock then serves until
Ctrl-C or SIGTERM. ``--rfc2217`` carries the cable's control lines too (``--brc rts`` wakes it).
"""

from __future__ import annotations

import math
import signal
import time
from collections.abc import Iterator
from contextlib import ExitStack, contextmanager
from pathlib import Path
from typing import Any

import click
import numpy as np

from antnav.cli.common import (
    FAULTS,
    FRACTION,
    OUTPUT_FILE,
    POSITIVE,
    boundary_option,
    check_world_marking,
    drawn_text,
    map_option,
    robot_id_option,
    seed_option,
    world_options,
    zenoh_config_option,
)
from antnav.driver.oi.spec import INTERNAL_CHARGER
from antnav.firmware_mock.oi_robot import FirmwareConfig
from antnav.firmware_mock.profiles import WorldProfile
from antnav.firmware_mock.sensors import CanLineSensorConfig
from antnav.firmware_mock.server import MockHandle, serve_mock
from antnav.localization.boundary_map import BoundaryMap
from antnav.localization.marking import BoundaryMarking

#: Truth goes out on Zenoh at most this often (wall seconds), however fast robot time runs.
ZENOH_TRUTH_INTERVAL = 0.05


class StartPose(click.ParamType):
    name = "x,y,theta"

    def convert(self, value: Any, param: click.Parameter | None, ctx: click.Context | None) -> tuple[float, ...]:
        if isinstance(value, tuple):
            return value
        try:
            pose = tuple(float(part) for part in str(value).split(","))
        except ValueError:
            pose = ()
        if len(pose) != 3 or not all(math.isfinite(v) for v in pose):
            self.fail(f"{value!r} is not a pose: give x,y,theta in metres and radians, e.g. 2.0,3.5,1.57", param, ctx)
        return pose


class TcpAddress(click.ParamType):
    name = "127.0.0.1:PORT"

    def convert(self, value: Any, param: click.Parameter | None, ctx: click.Context | None) -> int:
        if isinstance(value, int):
            return value
        host, _, port = str(value).rpartition(":")
        if host not in ("127.0.0.1", "localhost") or not port.isdigit() or int(port) > 65535:
            self.fail(f"{value!r} is not 127.0.0.1:PORT (the mock listens on loopback only; PORT 0 = any)", param, ctx)
        return int(port)


class CanSpec(click.ParamType):
    name = "INTERFACE:CHANNEL"

    def convert(self, value: Any, param: click.Parameter | None, ctx: click.Context | None) -> CanLineSensorConfig:
        if isinstance(value, CanLineSensorConfig):
            return value
        from antnav.driver.floor_signal import can_interfaces

        interface, _, channel = str(value).partition(":")
        if not interface or not channel:
            self.fail(f"{value!r} is not INTERFACE:CHANNEL, e.g. virtual:antnav or socketcan:vcan0", param, ctx)
        known = can_interfaces()
        if interface not in known:
            self.fail(f"unknown python-can interface {interface!r}; valid: {', '.join(sorted(known))}", param, ctx)
        return CanLineSensorConfig(interface=interface, channel=channel)


def _zenoh_truth_publisher(robot_id: str, zenoh_config: Path | None):
    """Open a Zenoh bus and a throttled truth listener publishing ``antnav/<robot-id>/truth``."""
    from antnav.hil.state import pose_dict
    from antnav.transport.zenoh_bus import BusError, free_tcp_endpoint, open_bus

    try:
        # Its own loopback port: the default endpoint belongs to the loop (`antnav run`).
        bus = open_bus(robot_id, zenoh_config, listen=[free_tcp_endpoint()])
    except BusError as exc:
        raise click.ClickException(str(exc)) from None
    last = [-math.inf]

    def publish(robot_time: float, pose: np.ndarray, stream_time: float | None) -> None:
        now = time.monotonic()
        if now - last[0] >= ZENOH_TRUTH_INTERVAL:
            last[0] = now
            bus.publish("truth", {"robot_time": robot_time, "pose": pose_dict(pose)})

    return bus, publish


@contextmanager
def _sigterm_recorded() -> Iterator[list[int]]:
    """From here on SIGTERM only appends to the yielded list. Installed before the port is announced: a
    client that stops the mock as soon as it has read the port gets a clean exit, not a kill.

    The handler only sets a flag: a handler that takes a lock (``Event.set``) while the main thread waits on
    the same Event deadlocked when a second signal arrived during the first.
    """
    signalled: list[int] = []
    previous = signal.signal(signal.SIGTERM, lambda signum, frame: signalled.append(signum))
    try:
        yield signalled
    finally:
        signal.signal(signal.SIGTERM, previous)


def _serve_until_signalled(mock: MockHandle, signalled: list[int]) -> None:
    """Serve until SIGTERM (recorded in ``signalled``), Ctrl-C or the mock stops by itself."""
    try:
        while not signalled and mock.running:
            time.sleep(0.05)
    except KeyboardInterrupt:
        pass


@click.command("mock")
@map_option
@click.option("--pty", "use_pty", is_flag=True, help="Serve on a new pseudo-terminal (the default).")
@click.option("--tcp", "tcp_port", type=TcpAddress(), default=None, help="Serve on a loopback TCP port instead.")
@click.option(
    "--rfc2217",
    "rfc2217_port",
    type=TcpAddress(),
    default=None,
    help="Serve RFC 2217 on a loopback TCP port instead: a serial port with control lines (rfc2217://...).",
)
@click.option(
    "--brc-line",
    type=click.Choice(["rts", "dtr", "none"]),
    default="rts",
    show_default=True,
    help="The control line the simulated cable wires to BRC (RFC 2217 only; none: a cable without it).",
)
@click.option(
    "--baud",
    type=click.Choice(["115200", "19200"]),
    default="115200",
    show_default=True,
    help="The rate the robot powers on at (19200: as after holding Clean 10 s at power-off).",
)
@click.option("--home-base", type=StartPose(), default=None, help="Where the robot stands when docked: x,y,theta.")
@click.option("--charger", is_flag=True, help="The internal charger's plug is in and powered.")
@click.option(
    "--speed",
    type=POSITIVE,
    default=1.0,
    show_default=True,
    help="Robot time runs N times faster than real time (a stream frame every 15/N ms).",
)
@click.option(
    "--noise",
    type=FRACTION,
    default=0.1,
    show_default=True,
    help="Fraction of floor readings replaced by a coin flip (the paper's noise factor).",
)
@seed_option
@click.option("--start", type=StartPose(), default=None, help="Start pose x,y,theta (default: random from --seed).")
@click.option("--faults", type=FAULTS, default=None, help="Faults, e.g. drop=0.01,flip=0.001,stall=2s@60s.")
@click.option(
    "--truth-file",
    type=OUTPUT_FILE,
    default=None,
    help="Write the true pose as JSON lines every 50 ms of robot time (robot_time, x, y, theta, wheel speeds left and "
    "right in m/s, OI mode, wall_time, stream_time: the serial driver's robot time of that moment).",
)
@click.option(
    "--can", "can_config", type=CanSpec(), default=None, help="Also send a CAN line sensor, e.g. virtual:antnav."
)
@click.option("--zenoh", "use_zenoh", is_flag=True, help="Publish the truth on Zenoh (antnav/<robot-id>/truth).")
@world_options
@boundary_option()
@robot_id_option("mock")
@zenoh_config_option
def command(
    boundary: BoundaryMap,
    use_pty: bool,
    tcp_port: int | None,
    rfc2217_port: int | None,
    brc_line: str,
    baud: str,
    home_base: tuple[float, float, float] | None,
    charger: bool,
    speed: float,
    noise: float,
    seed: int,
    start: tuple[float, float, float] | None,
    faults: str | None,
    truth_file: Path | None,
    can_config: CanLineSensorConfig | None,
    use_zenoh: bool,
    world: WorldProfile,
    boundary_marking: BoundaryMarking,
    robot_id: str,
    zenoh_config: Path | None,
) -> int:
    """Serve a simulated Create 2 (Open Interface over a pty or TCP) until Ctrl-C; prints the port first.

    With ``--boundary line:WIDTH`` the field is marked by tape: the cliff sensors see the tape's level
    within WIDTH/2 of the map's rings and the floor's everywhere else (give `antnav run` the same option)."""
    if sum((use_pty, tcp_port is not None, rfc2217_port is not None)) > 1:
        raise click.UsageError("choose one of --pty, --tcp and --rfc2217")
    check_world_marking(world, boundary_marking)
    transport = "tcp" if tcp_port is not None else "rfc2217" if rfc2217_port is not None else "pty"
    firmware = FirmwareConfig(baud=int(baud), home_base=home_base, charging_sources=INTERNAL_CHARGER if charger else 0)
    with ExitStack() as stack:
        signalled = stack.enter_context(_sigterm_recorded())
        truth_listener = None
        if use_zenoh:
            bus, truth_listener = _zenoh_truth_publisher(robot_id, zenoh_config)
            stack.enter_context(bus)
        try:
            mock = stack.enter_context(
                serve_mock(
                    boundary,
                    transport=transport,
                    port=tcp_port or rfc2217_port or 0,
                    speed=speed,
                    noise=noise,
                    seed=seed,
                    start=start,
                    faults=faults,
                    truth_file=truth_file,
                    can=can_config,
                    firmware=firmware,
                    brc_line=None if brc_line == "none" else brc_line,
                    world=world,
                    marking=boundary_marking,
                )
            )
        except ValueError as exc:
            raise click.UsageError(str(exc)) from None
        except OSError as exc:
            raise click.ClickException(f"cannot start the mock: {exc}") from None
        click.echo(f"port: {mock.port}")
        if truth_listener is not None:
            mock.add_truth_listener(truth_listener)
            click.echo(f"zenoh: {', '.join(bus.listen_endpoints)} (antnav/{robot_id}/truth)")
        click.get_text_stream("stdout").flush()
        click.echo(
            f"antnav mock: {boundary.name} ({boundary_marking}) at speed {speed:g}, seed {seed}, world {world.name}"
            f"{drawn_text(mock.world.drawn())}; Ctrl-C to stop",
            err=True,
        )
        _serve_until_signalled(mock, signalled)
    return 0
