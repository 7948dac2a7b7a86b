"""The mock Create 2's battery and charger: which charging state (packet 21) and which battery current.

Pure: state of charge, battery temperature, OI mode and whether a powered charger is present in; the
charging state and the charging current out. What the spec says (p.4, p.7, p.28): the battery charges in
Passive mode on a powered charger (the home base, or the internal charger's plug); Safe and Full never
charge ("charging terminates when you enter Safe Mode"), and there the battery discharges even on the
charger. Where the spec is silent, the mock's charger works like this (a reasonable NiMH charger, not
iRobot's firmware, which is not published):

- Reconditioning Charging below :attr:`BatteryConfig.recondition_below` of the capacity, at a low current;
- Full Charging up to :attr:`BatteryConfig.trickle_from`, at the charge current;
- Trickle Charging up to full, at a small current;
- Waiting once full: the charger powers the robot and the battery rests (no current);
- Charging Fault Condition while the battery is outside :attr:`BatteryConfig.charge_temperature_c`
  (no current).

While the OI sleeps the battery feeds only :attr:`BatteryConfig.sleep_current_ma`.
"""

from __future__ import annotations

from dataclasses import dataclass

from antnav.driver.oi.spec import ChargingState


@dataclass(frozen=True)
class BatteryConfig:
    """A simple battery: a charge in mAh drained by a base load plus the motors' currents, and its charger."""

    capacity_mah: float = 2600.0
    initial_charge_mah: float = 2400.0
    idle_current_ma: float = 180.0
    #: Motor current per wheel at full speed (0.5 m/s), on top of a small base when it turns.
    wheel_current_full_ma: float = 450.0
    wheel_current_base_ma: float = 80.0
    main_brush_current_ma: float = 300.0
    side_brush_current_ma: float = 120.0
    charge_current_ma: float = 1500.0
    recondition_current_ma: float = 300.0
    trickle_current_ma: float = 60.0
    #: Fractions of the capacity where reconditioning ends and trickle charging begins.
    recondition_below: float = 0.05
    trickle_from: float = 0.95
    #: The charger charges only within this battery temperature range (degrees C).
    charge_temperature_c: tuple[float, float] = (0.0, 45.0)
    #: What the sleeping robot draws.
    sleep_current_ma: float = 5.0
    empty_voltage_mv: float = 12000.0
    full_voltage_mv: float = 16500.0
    temperature_c: float = 25.0


def charging(
    battery: BatteryConfig, charge_mah: float, temperature_c: float, passive: bool, charger_present: bool
) -> tuple[ChargingState, float | None]:
    """Packet 21 and the current into the battery in mA; None when not charging (the robot's load drains it)."""
    if not (charger_present and passive):
        return ChargingState.NOT_CHARGING, None
    low, high = battery.charge_temperature_c
    if not low <= temperature_c <= high:
        return ChargingState.FAULT, 0.0
    fraction = charge_mah / battery.capacity_mah
    if fraction < battery.recondition_below:
        return ChargingState.RECONDITIONING, battery.recondition_current_ma
    if fraction < battery.trickle_from:
        return ChargingState.FULL_CHARGING, battery.charge_current_ma
    if charge_mah < battery.capacity_mah:
        return ChargingState.TRICKLE, battery.trickle_current_ma
    return ChargingState.WAITING, 0.0
