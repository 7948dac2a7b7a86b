"""The wall follower of the paper (Algorithm 1): steer along the boundary with one binary sensor.

The sensor mean mu_d is smoothed exponentially; the controller drives it towards 0.5, i.e. the sensor
wiggles across the boundary line. Sensor inside the field (d < 0) turns the robot right, outside turns it
left, so the boundary stays on the robot's *right* and the robot travels counter-clockwise around the
(counter-clockwise) field: the vertex order of :class:`~antnav.localization.boundary_map.BoundaryMap`.

Besides the paper's algorithm this module fixes the reference code's weak spots. Each fix is a switch
whose default is the paper's behaviour; the ``antnav`` method turns them on (see localization.config):

* the mean is updated once on the step that switches from searching to following (the reference code
  updates it twice, so one reading counts double);
* the relative velocity starts at 1 when following starts, continuing the search speed v0 (starting at 0
  makes the robot brake hard at the first contact, a jolt that shows up as odometry error);
* when the boundary is lost (for ``lost_timeout`` seconds a slow average of the readings says "mostly
  inside" or "mostly outside": the robot turns on the spot deep inside or outside the field, typically
  after a few sensor flips in a row faked a contact) it searches again: inside it drives straight like
  at the start; outside it heads back to the pose where its sensor last surely was over the field, by
  odometry, when it is given its odometry pose (over a few metres odometry is good to centimetres), and
  turns there to the heading it had, which puts the sensor back over the field; without one it turns
  back towards the field (on its left) and drives straight back (``recover_turn``, ``recover_straight``).
  If the field has still not come, a slowly widening counter-clockwise spiral until the sensor is back
  inside. A spiral alone drifts away from the field on a slipping lawn, one loop after another.
  Every new contact starts a new *episode*, so the path recorded since a fake contact can be discarded.

Pure code on plain floats (it runs every 50 ms next to the particle filter, numpy scalars would be slow).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum


@dataclass(frozen=True)
class Command:
    """A velocity command for a differential drive: v forward (m/s), omega counter-clockwise (rad/s)."""

    v: float
    omega: float


STOP = Command(0.0, 0.0)


@dataclass(frozen=True)
class WallFollowerConfig:
    """Parameters of Algorithm 1 and of antnav's fixes; defaults are the paper's (fixes off)."""

    #: Smoothing factor of the sensor mean mu_d (paper: 0.7); small values react fast but jerk.
    a_mu: float = 0.7
    #: Smoothing factor of the relative forward velocity (paper: 0.7).
    a_v: float = 0.7
    #: Wiggle period in steps (paper: 100 steps = 5 s at 20 Hz); widens the scanned strip.
    K: int = 100
    #: Maximum forward velocity, m/s (paper: 0.3).
    v0: float = 0.3
    #: Maximum angular velocity, rad/s (paper: 0.6).
    omega0: float = 0.6
    #: Searching stops when mu_d drops to this value. The paper's text says 0.5, but with a_mu = 0.7 two
    #: flipped readings in a row (1.0 -> 0.7 -> 0.49) then fake a contact deep inside the field, about once
    #: per 20 s at 10 % noise; the reference code that produced the paper's numbers used 0.3.
    contact_threshold: float = 0.3
    #: Searching stops once mu_d has been at or below the threshold for this many steps in a row (paper:
    #: 1); recovering outside the field stops once mu_d has been above 1 - threshold as long. Driving
    #: straight out of the field keeps the sensor outside, while noise seldom flips several readings in a
    #: row: 3 steps (about 6 outside readings) cost 0.1 m of overshoot and make a fake contact rare even at
    #: 40 % noise (and a burst of wrong readings outside rarely fakes the field).
    contact_steps: int = 1
    #: Searching speed as a fraction of v0: on tape the sensor must read the tape several times on its way
    #: through, or a noisy reading makes the crossing look like two flipped readings (localization.tape_side).
    search_speed: float = 1.0
    #: Update mu_d once on the switch step (True) or twice like the reference code (False).
    single_mean_update: bool = False
    #: Relative velocity when following starts: 1 continues at v0, 0 is the reference code's hard brake.
    initial_relative_velocity: float = 0.0
    #: Seconds the slow reading average must stay beyond ``lost_level`` (or below 1 - lost_level) before
    #: the boundary counts as lost (inf: never, like the paper).
    lost_timeout: float = math.inf
    #: Time constant (s) of the slow reading average; while following it hovers around 0.5.
    lost_window: float = 2.0
    #: Fraction of "inside" readings above which the robot is deep inside (1 - it: deep outside). Must stay
    #: below the inside rate 1 - noise/2 of the noisiest sensor to be handled (0.8 at 40 % noise).
    lost_level: float = 0.7
    #: Forward velocity of the recovery spiral (outside the field) as a fraction of v0.
    spiral_speed: float = 0.5
    #: Initial radius (m) of the recovery spiral and how much it widens per loop (m): an Archimedean spiral,
    #: whose arms lie ``spiral_growth`` apart, so that it sweeps the ground round the pose where it started
    #: ring by ring. (A radius that grew by a rate per *second* tripled every loop at these speeds: 0.4 m,
    #: 1.2 m, 3.8 m, ...; a few loops and the robot circled metres away from where it lost the field.)
    spiral_radius: float = 0.4
    spiral_growth: float = 0.3
    #: Before the spiral: turn left on the spot by this much (rad), then drive straight back this far (m).
    #: 0 turns and 0 metres: the spiral at once (the reference behaviour).
    recover_turn: float = 0.0
    recover_straight: float = 0.0


#: Homing outside the field reaches the robot's position where its sensor was last over the field within
#: this distance (m), and its heading there within this angle (rad).
HOME_REACHED = 0.1
HOME_HEADING_REACHED = 0.1


def _wrap(angle: float) -> float:
    return math.atan2(math.sin(angle), math.cos(angle))


class Mode(IntEnum):
    SEARCH = 0  # drive straight until the sensor leaves the field
    FOLLOW = 1  # Algorithm 1, mode 1
    RECOVER = 2  # boundary lost outside the field: widening spiral until the sensor is inside again


class WallFollower:
    """Algorithm 1 as a small state machine; call :meth:`step` once per sensor reading."""

    def __init__(self, config: WallFollowerConfig, period: float) -> None:
        self.config = config
        self.period = float(period)
        self.mode = Mode.SEARCH
        self.mean = 1.0  # the paper assumes the robot starts inside the field
        self.relative_velocity = 0.0
        self.k = 0
        #: Incremented at every new boundary contact (after searching or recovering); 0 before the first.
        self.episode = 0
        #: How often the boundary was lost while following.
        self.losses = 0
        self._lost_steps = math.inf if math.isinf(config.lost_timeout) else round(config.lost_timeout / self.period)
        self.slow_mean = 1.0
        self._sure_steps = 0  # consecutive steps of evidence for a contact (searching) or the field (recovering)
        self._slow_gain = self.period / config.lost_window
        self._steps_off_boundary = 0
        self._recover_time = 0.0
        #: Odometry pose (x, y, theta) of the robot when its sensor was last surely over the field (its mean
        #: above 1 - contact_threshold, the evidence recovering asks for: one or two flipped readings outside
        #: are not the field), in any mode but recovering: after searching straight out of the field it is
        #: the pose just before the crossing, and a robot lifted and set down elsewhere records its new ground
        #: at once.
        self._last_inside: tuple[float, float, float] | None = None
        self._homing = False
        self._turning_home = False  # homing reached the position: turning to the heading it had there
        self._leave_steps = 0  # steps of the turn on the spot that leaving a boundary starts with

    @property
    def following(self) -> bool:
        """True while the robot follows the boundary (not searching for it)."""
        return self.mode == Mode.FOLLOW

    @property
    def last_inside(self) -> tuple[float, float, float] | None:
        """Odometry pose (x, y, theta) where the sensor was last surely over the field (None before)."""
        return self._last_inside

    def search(self) -> None:
        """Start over: drive straight until the next boundary contact (used after leaving the boundary)."""
        self.mode = Mode.SEARCH
        self.mean = 1.0
        self._sure_steps = 0
        self._leave_steps = 0

    def leave(self, turn: float = 0.5 * math.pi) -> None:
        """Leave the boundary being followed for another: turn left on the spot by ``turn`` (rad), away from
        the boundary on the robot's right, then search straight on. Readings during the turn are ignored
        (the sensor sweeps back over the line it leaves)."""
        self.search()
        self._leave_steps = math.ceil(abs(turn) / (self.config.omega0 * self.period))

    def recover(self, home: tuple[float, float, float]) -> None:
        """Recover as if the boundary had been lost outside the field, homing to ``home`` (an odometry pose):
        on tape a search that drove farther than the field is wide has gone beyond the tape unnoticed."""
        self.mode = Mode.RECOVER
        self._sure_steps = 0
        self._leave_steps = 0
        self._recover_time = 0.0
        self._last_inside = (float(home[0]), float(home[1]), float(home[2]))
        self._homing = True
        self._turning_home = False

    def set_last_inside(self, pose: tuple[float, float, float]) -> None:
        """Correct the pose where the sensor was last surely over the field: on tape the side memory learns
        only after a while that a visit crossed the tape, and the poses since were not over the field."""
        self._last_inside = (float(pose[0]), float(pose[1]), float(pose[2]))

    def step(self, inside: bool, pose: tuple[float, float, float] | list[float] | None = None) -> Command:
        """One control step with the latest binary reading (True: sensor over the field) and, if known, the
        robot's odometry pose (x, y, theta), which the recovery outside the field uses to head back."""
        cfg = self.config
        if self._leave_steps > 0:
            self._leave_steps -= 1
            self.k += 1
            return Command(0.0, cfg.omega0)
        s = 1.0 if inside else 0.0
        self.mean = cfg.a_mu * self.mean + (1.0 - cfg.a_mu) * s
        self.slow_mean += self._slow_gain * (s - self.slow_mean)
        if self.mode == Mode.SEARCH:
            self._sure_steps = self._sure_steps + 1 if self.mean <= cfg.contact_threshold else 0
        elif self.mode == Mode.RECOVER:
            # back over the field: as sure as a contact is (a burst of wrong readings outside is not the field)
            self._sure_steps = self._sure_steps + 1 if self.mean > 1.0 - cfg.contact_threshold else 0
        if self.mode == Mode.SEARCH and self._sure_steps >= cfg.contact_steps:
            self._start_following()
            if not cfg.single_mean_update:  # the reference code falls through into mode 1
                self.mean = cfg.a_mu * self.mean + (1.0 - cfg.a_mu) * s
        elif self.mode == Mode.RECOVER and self._sure_steps >= cfg.contact_steps:
            self._start_following()
        if self.mode == Mode.FOLLOW and self._boundary_lost():
            self.losses += 1
            if self.mean > 0.5:
                self.mode = Mode.SEARCH
            else:
                self.mode = Mode.RECOVER
                self._recover_time = 0.0
                self._homing = pose is not None and self._last_inside is not None
                self._turning_home = False
            self._sure_steps = 0
        if pose is not None and self.mean > 1.0 - cfg.contact_threshold and self.mode != Mode.RECOVER:
            # Not while recovering: outside the field a burst of flipped readings lifts the mean as high but
            # ends no recovery (that takes contact_steps of it), and would move home to where the field was not.
            self._last_inside = (float(pose[0]), float(pose[1]), float(pose[2]))
        if self.mode == Mode.SEARCH:
            command = Command(cfg.search_speed * cfg.v0, 0.0)
        elif self.mode == Mode.FOLLOW:
            command = self._follow()
        elif self._homing and pose is not None:
            command = self._home(pose)
        else:
            command = self._spiral()
        self.k += 1
        return command

    def _start_following(self) -> None:
        self.mode = Mode.FOLLOW
        self.episode += 1
        self.relative_velocity = self.config.initial_relative_velocity
        self.slow_mean = 0.5
        self._steps_off_boundary = 0

    def _boundary_lost(self) -> bool:
        """True once the slow average has said "deep inside" or "deep outside" for lost_timeout and the
        sensor still says so: a robot turning a convex corner slowly (a short lever arm, the wheels just
        outside) has its sensor outside for seconds and may come back across the line just as the time is
        up; that is the boundary, and searching straight into the field would throw the path away."""
        level = self.config.lost_level
        if 1.0 - level <= self.slow_mean <= level:
            self._steps_off_boundary = 0
            return False
        self._steps_off_boundary += 1
        deep_inside = self.slow_mean > level
        return self._steps_off_boundary > self._lost_steps and (self.mean > 0.5) == deep_inside

    def _follow(self) -> Command:
        cfg = self.config
        d = 2.0 * (0.5 - self.mean)
        self.relative_velocity = cfg.a_v * self.relative_velocity + (1.0 - cfg.a_v) * (1.0 - abs(d))
        omega = 0.5 * (d + math.cos(2.0 * math.pi * self.k / cfg.K)) * cfg.omega0
        return Command(self.relative_velocity * cfg.v0, omega)

    def _home(self, pose: tuple[float, float, float] | list[float]) -> Command:
        """Head for the odometry pose where the sensor was last surely over the field: drive to its position,
        then turn on the spot to its heading, which puts the sensor back where it read the field. A robot
        that lost the boundary turning on the spot (its sensor a short lever arm ahead, the wheels just
        outside) is already at that position; only the heading brings the field back. If the field has
        still not come, the spiral (at once: the turn and straight leg assume a heading pointing out of the
        field, which the robot no longer has)."""
        cfg = self.config
        assert self._last_inside is not None
        x, y, heading = self._last_inside
        dx, dy = x - pose[0], y - pose[1]
        if not self._turning_home and math.hypot(dx, dy) < HOME_REACHED:
            self._turning_home = True
        if self._turning_home:
            error = _wrap(heading - pose[2])
            if abs(error) < HOME_HEADING_REACHED:
                self._homing = False
                self._recover_time = cfg.recover_turn / cfg.omega0 + cfg.recover_straight / (cfg.spiral_speed * cfg.v0)
                return self._spiral()
            return Command(0.0, max(-cfg.omega0, min(cfg.omega0, 2.0 * error)))
        error = _wrap(math.atan2(dy, dx) - pose[2])
        omega = max(-cfg.omega0, min(cfg.omega0, 2.0 * error))
        return Command(cfg.spiral_speed * cfg.v0 * max(0.0, math.cos(error)) ** 2, omega)

    def _spiral(self) -> Command:
        """Recovery outside the field: turn back, drive back, then spiral (see the module docstring)."""
        cfg = self.config
        v = cfg.spiral_speed * cfg.v0
        elapsed = self._recover_time
        self._recover_time += self.period
        turning = cfg.recover_turn / cfg.omega0
        if elapsed < turning:
            return Command(0.0, cfg.omega0)
        straight = cfg.recover_straight / v
        if elapsed < turning + straight:
            return Command(v, 0.0)
        # Radius r growing spiral_growth per loop at speed v: dr/dt = growth / (2 pi) * v / r, so r^2 grows
        # linearly, by growth * v / pi per second.
        radius = math.sqrt(cfg.spiral_radius**2 + cfg.spiral_growth * v * (elapsed - turning - straight) / math.pi)
        return Command(v, min(v / radius, cfg.omega0))
