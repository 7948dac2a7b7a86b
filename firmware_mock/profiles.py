"""World profiles: which physics the simulated Create 2 and its floor follow, and every quantity's name.

Two profiles:

- ``paper``: the paper's model exactly (firmware_mock.world.SimulatedWorld): a calibrated velocity motion
  model, encoders that count the commanded travel, an exact map, readings replaced by fair coin flips at
  the noise factor. It has no settings; the same seed gives bit-for-bit the same runs as before profiles.
- ``create2``: a physical model of a real Create 2 on a real lawn (firmware_mock.create2_world): systematic
  wheel errors and slip under encoders that count the wheels' real turning, a sensor mounted a little off
  its nominal position, a true boundary that differs from the surveyed map, floor disturbances that read
  wrong in runs, reflectance that varies over the floor, and bursty sensor noise.

Every ``create2`` quantity is a named setting (``--world-set NAME=VALUE``). An ``..._error`` setting is the
*bound* of a systematic error drawn once per run from the run's seed (uniform within +-bound); its fixing
twin (``wheel_base_scale``, ``wheel_ratio``, ``wheel_scale``, ``sensor_dx``/``sensor_dy``) sets the value
exactly instead. The localizer never sees any of them: it gets the nominal robot model, the nominal
sensor offset and the map file.
"""

from __future__ import annotations

from collections.abc import Iterable

from antnav.firmware_mock.settings import Setting, SettingError, Settings, changed, resolve
from antnav.localization.marking import BoundaryMarking

PROFILE_NAMES: tuple[str, ...] = ("paper", "create2")
DEFAULT_PROFILE = "paper"
OPTION = "--world-set"
#: A world profile: its name and every setting resolved (an alias that says what the settings are for).
WorldProfile = Settings


#: The create2 profile's quantities, grouped by concern (wheels, sensor mounting, survey, floor, signal, noise).
CREATE2_SETTINGS: tuple[Setting, ...] = (
    # wheels and encoders (firmware_mock.wheels)
    Setting("wheel_base_error", 0.03, 0.0, 0.2, "bound of the relative wheel-base error: true = nominal x (1+e)"),
    Setting("wheel_base_scale", None, 0.8, 1.2, "true / nominal wheel base, fixed instead of drawn"),
    Setting("wheel_radius_error", 0.01, 0.0, 0.1, "bound of the right/left wheel-radius ratio error"),
    Setting("wheel_ratio", None, 0.9, 1.1, "true right / left wheel radius, fixed instead of drawn"),
    Setting("wheel_diameter_error", 0.0, 0.0, 0.1, "bound of the mean wheel-diameter error (distance scale)"),
    Setting("wheel_scale", None, 0.9, 1.1, "true / nominal mean wheel diameter, fixed instead of drawn"),
    Setting("slip", 0.02, 0.0, 0.3, "mean fraction of each wheel's travel lost to slip"),
    Setting("slip_time", 0.3, 0.01, 10.0, "correlation time of the slip, s"),
    Setting("turn_slip", 1.0, 0.0, 10.0, "extra slip when turning on the spot: slip x (1 + turn_slip)"),
    Setting("speed_noise", 0.01, 0.0, 0.2, "relative std of the wheel speed controller's tracking error"),
    Setting("speed_noise_time", 0.1, 0.01, 10.0, "correlation time of the tracking error, s"),
    # sensor mounting (firmware_mock.create2_world)
    Setting("sensor_mount_error", 0.01, 0.0, 0.05, "bound (m) of each sensor's distance from its nominal position"),
    Setting("sensor_dx", None, -0.05, 0.05, "every sensor's true - nominal x (m, base_link), fixed"),
    Setting("sensor_dy", None, -0.05, 0.05, "every sensor's true - nominal y (m, base_link), fixed"),
    # survey error (firmware_mock.survey)
    Setting("survey_error", 0.03, 0.0, 0.2, "largest distance (m) of the true boundary from the map"),
    Setting("survey_wavelength", 5.0, 0.5, 1000.0, "shortest wavelength (m) of that error along the boundary"),
    # floor disturbances (firmware_mock.floor)
    Setting("patches", 4, 0, 100, "bare patches and leaves per run (discs that read the other surface)", True),
    Setting("patch_radius", 0.15, 0.01, 2.0, "largest patch radius, m (drawn within 1/3..1 of it)"),
    Setting("shadows", 1, 0, 20, "shadows per run (discs that dim the signal)", True),
    Setting("shadow_radius", 0.8, 0.05, 5.0, "largest shadow radius, m"),
    Setting("shadow_depth", 0.35, 0.0, 1.0, "fraction of the signal a shadow takes away"),
    Setting("wet_stripes", 1, 0, 20, "wet stripes per run (strips that dim the signal over their length)", True),
    Setting("wet_length", 2.0, 0.1, 20.0, "largest wet stripe length, m"),
    Setting("wet_width", 0.15, 0.01, 2.0, "largest wet stripe width, m"),
    Setting("wet_depth", 0.6, 0.0, 1.0, "fraction of the signal a wet stripe takes away (water absorbs infrared)"),
    Setting("disturbance_spread", 0.3, 0.0, 5.0, "largest distance (m) of a disturbance's centre from the boundary"),
    # cliff signal levels (firmware_mock.floor)
    Setting("field_level", 2600.0, 0.0, 4095.0, "mean cliff signal over the field (0-4095)"),
    Setting("outside_level", 700.0, 0.0, 4095.0, "mean cliff signal outside the field (0-4095)"),
    Setting("tape_level", 300.0, 0.0, 4095.0, "mean cliff signal over the tape of --boundary line:W (black tape)"),
    Setting("reflectance_variation", 0.15, 0.0, 0.5, "relative std of the levels across the floor"),
    Setting("reflectance_wavelength", 2.0, 0.1, 100.0, "typical size (m) of brighter/darker floor patches"),
    Setting("signal_sigma", 60.0, 0.0, 1000.0, "std of the Gaussian noise on the cliff signal"),
    # sensor noise in time (firmware_mock.floor)
    Setting("burst_share", 0.5, 0.0, 1.0, "share of the --noise coin flips that come in bursts"),
    Setting("burst_fraction", 0.05, 0.001, 0.5, "fraction of the time the sensor is in a burst"),
    Setting("burst_time", 0.5, 0.01, 60.0, "mean burst duration, s"),
)

#: ``--world-set`` assignments that make the create2 world ideal: no wheel, mounting or survey errors, no
#: slip, no floor disturbances, one exact level per surface (tests turn single errors back on).
IDEAL_CREATE2: tuple[str, ...] = (
    "wheel_base_error=0",
    "wheel_radius_error=0",
    "slip=0",
    "speed_noise=0",
    "sensor_mount_error=0",
    "survey_error=0",
    "patches=0",
    "shadows=0",
    "wet_stripes=0",
    "reflectance_variation=0",
    "signal_sigma=0",
)

PROFILE_SETTINGS: dict[str, tuple[Setting, ...]] = {"paper": (), "create2": CREATE2_SETTINGS}


def world_profile(name: str, assignments: Iterable[str] = ()) -> WorldProfile:
    """Resolve ``--world NAME`` and ``--world-set KEY=VALUE ...``; :class:`SettingError` on bad input."""
    profile = resolve("world", name, PROFILE_SETTINGS, assignments, OPTION)
    if name == "create2":
        _check_create2(profile)
    return profile


def _check_create2(profile: WorldProfile) -> None:
    if abs(profile.number("field_level") - profile.number("outside_level")) < 1.0:
        raise SettingError("--world-set field_level and outside_level must differ, or the boundary is invisible")
    if (profile["sensor_dx"] is None) != (profile["sensor_dy"] is None):
        raise SettingError("--world-set sensor_dx and sensor_dy fix the mounting error together: give both")


def check_marking(profile: WorldProfile, marking: BoundaryMarking) -> None:
    """A tape the sensor cannot tell from the floor is an invisible boundary: refuse it (SettingError)."""
    if (
        marking.tape
        and profile.name == "create2"
        and abs(profile.number("field_level") - profile.number("tape_level")) < 1.0
    ):
        raise SettingError("--world-set field_level and tape_level must differ, or the tape is invisible")


def profile_help(name: str) -> str:
    """The settings of a profile, for ``--help`` and the README."""
    return "; ".join(setting.describe() for setting in PROFILE_SETTINGS[name])


def assignments_of(profile: WorldProfile) -> list[str]:
    """``KEY=VALUE`` strings that rebuild ``profile`` (to pass it on to another process)."""
    return changed(profile, PROFILE_SETTINGS[profile.name])


PAPER = world_profile("paper")
