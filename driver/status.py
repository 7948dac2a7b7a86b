"""What `antnav status` reports about a Create 2: a pure function of the packets it streamed, in SI units.

Battery charge and capacity stay in mAh (the robot's own unit, and what a charger label says); voltage in
V, current in A (negative: discharging), temperature in degrees C. Charging states carry the spec's own
names (p.28). The four cliff signals (packets 28-31, 0-4095) come as every sample read, so a reader sees
how steady they are; everything else is from the last sample.
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from typing import Any

from antnav.driver.oi import codec
from antnav.driver.oi.spec import CHARGING_STATE_NAMES, ChargingState, OIMode

#: Streamed for a status besides the loop's packets: battery current (23) and temperature (24).
STATUS_PACKETS: tuple[int, ...] = (23, 24)
#: Cliff sensors in the order of packets 9-12 and 28-31.
CLIFF_SENSORS: tuple[tuple[str, int, int], ...] = (
    ("left", 9, 28),
    ("front_left", 10, 29),
    ("front_right", 11, 30),
    ("right", 12, 31),
)
#: The firmware version in the Reset banner, e.g. r3_robot/tags/release-3.4.1 or ...release-stm32-3.7.7.
FIRMWARE_VERSION = re.compile(r"r\d[-_]robot/tags/release-[\w.-]*\w")


def mode_name(value: int | None) -> str | None:
    if value is None:
        return None
    try:
        return OIMode(value).name.lower()
    except ValueError:
        return f"unknown ({value})"


def charging_state_name(value: int) -> str:
    try:
        return CHARGING_STATE_NAMES[ChargingState(value)]
    except ValueError:
        return f"unknown ({value})"


def firmware_version(banner: str) -> str | None:
    """The firmware version named in a Reset banner, or None."""
    match = FIRMWARE_VERSION.search(banner)
    return match.group(0) if match else None


def status_report(
    samples: Sequence[Mapping[int, int]],
    *,
    port: str,
    baud: int,
    connected_at: int,
    mode_before: int | None,
    banner: str | None,
) -> dict[str, Any]:
    """The report of ``samples`` (decoded stream frames, oldest first; at least one)."""
    last = samples[-1]
    sources = codec.decode_bits(34, last[34])
    bumps = codec.decode_bits(7, last[7])
    charge, capacity = last[25], last[26]
    return {
        "port": port,
        "baud": baud,
        "connected_at_baud": connected_at,
        "oi_mode": mode_name(last[35]),
        "oi_mode_before": mode_name(mode_before) or "off",
        "battery": {
            "charge_mah": charge,
            "capacity_mah": capacity,
            "percent": round(100.0 * charge / capacity, 1) if capacity else None,
            "voltage_v": last[22] / 1000.0,
            "current_a": last[23] / 1000.0,
            "temperature_c": last[24],
        },
        "charging": {
            "state": charging_state_name(last[21]),
            "state_code": last[21],
            "charger_present": bool(last[34]),
            "home_base": sources.home_base,
            "internal_charger": sources.internal_charger,
        },
        "cliff": {
            name: {"cliff": bool(last[bit]), "signal": [sample[signal] for sample in samples]}
            for name, bit, signal in CLIFF_SENSORS
        },
        "encoders": {"left": last[43], "right": last[44]},
        "bumps": {"left": bumps.bump_left, "right": bumps.bump_right},
        "wheel_drops": {"left": bumps.wheel_drop_left, "right": bumps.wheel_drop_right},
        "firmware": None if banner is None else {"version": firmware_version(banner), "banner": banner},
        "samples": len(samples),
    }


def status_text(report: Mapping[str, Any]) -> str:
    """The report for a person: a few aligned lines."""
    battery, charging = report["battery"], report["charging"]
    chargers = [name for name in ("home_base", "internal_charger") if charging[name]]
    cliffs = "  ".join(
        f"{name} {min(c['signal'])}-{max(c['signal'])}{' CLIFF' if c['cliff'] else ''}"
        for name, c in report["cliff"].items()
    )
    pressed = [f"bump {side}" for side, on in report["bumps"].items() if on]
    pressed += [f"wheel drop {side}" for side, on in report["wheel_drops"].items() if on]
    percent = "?" if battery["percent"] is None else f"{battery['percent']:.0f}"
    lines = [
        f"port       {report['port']} at {report['baud']} baud"
        + (f" (switched from {report['connected_at_baud']})" if report["connected_at_baud"] != report["baud"] else ""),
        f"OI mode    {report['oi_mode']} (was {report['oi_mode_before']})",
        f"battery    {percent} %  {battery['charge_mah']}/{battery['capacity_mah']} mAh  {battery['voltage_v']:.2f} V  "
        f"{battery['current_a']:+.2f} A  {battery['temperature_c']} C",
        f"charging   {charging['state']}" + (f" on {', '.join(chargers).replace('_', ' ')}" if chargers else ""),
        f"cliff      {cliffs}",
        f"encoders   left {report['encoders']['left']}  right {report['encoders']['right']}",
        f"bumpers    {', '.join(pressed) or 'none pressed, wheels down'}",
    ]
    if report["firmware"] is not None:
        lines.append(f"firmware   {report['firmware']['version'] or 'not named in the banner'}")
    return "\n".join(lines)
