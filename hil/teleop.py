"""Keyboard teleoperation as sans-I/O state machines: terminal bytes in, keys out; keys in, body velocity out.

Hold-to-drive on a terminal: a terminal sends a key once when it is pressed and then, after the
keyboard's repeat delay (250 ms on the Linux console, 500 ms on GNOME, Windows and macOS, 660 ms on bare
X11), again every 30-40 ms while it is held; it never says when a key is released. So a motion lasts
while its key keeps coming: :data:`FIRST_HOLD` after the first event (long enough for most repeat delays,
so that holding a key does not stutter) and :data:`REPEAT_HOLD` after a repeat. No key, no motion: a
single tap moves the robot for at most FIRST_HOLD. Space, Escape and every key that is not a motion stop
at once; ``q`` quits.

Nothing here reads a terminal or a clock: the shell (``antnav drive``, cli/drive.py) feeds the bytes it
read and the times it read them, and sends the velocity :meth:`Teleop.command` answers.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

#: Seconds a motion lasts after its first key event, and after each repeated one.
FIRST_HOLD = 0.55
REPEAT_HOLD = 0.3
#: A lone Escape is told from the start of an arrow key's sequence by the silence after it (seconds).
ESCAPE_WAIT = 0.05


class Key(Enum):
    FORWARD = "forward"
    BACKWARD = "backward"
    LEFT = "left"
    RIGHT = "right"
    STOP = "stop"
    QUIT = "quit"


#: Motion keys: WASD (either case) and the arrow keys' final bytes (ESC [ A or, in application mode, ESC O A).
_LETTERS = {b"w": Key.FORWARD, b"s": Key.BACKWARD, b"a": Key.LEFT, b"d": Key.RIGHT, b"q": Key.QUIT}
_ARROWS = {b"A": Key.FORWARD, b"B": Key.BACKWARD, b"D": Key.LEFT, b"C": Key.RIGHT}
_ESC = 0x1B


class KeyDecoder:
    """Terminal input (cbreak mode) to keys. Escape sequences other than the four arrows (function keys,
    modified arrows) and every unknown byte are :attr:`Key.STOP`."""

    def __init__(self) -> None:
        self._pending = bytearray()
        self._pending_since = 0.0

    def feed(self, data: bytes, now: float) -> list[Key]:
        """The keys completed by ``data`` (read at ``now``); an unfinished escape sequence waits."""
        keys: list[Key] = []
        if data and not self._pending:
            self._pending_since = now
        self._pending += data
        while self._pending:
            key, used = _decode(bytes(self._pending))
            if used == 0:  # an escape sequence still arriving
                break
            del self._pending[:used]
            self._pending_since = now
            keys.append(key)
        return keys + self.flush(now)

    def flush(self, now: float) -> list[Key]:
        """A lone Escape (nothing followed it within :data:`ESCAPE_WAIT`) is a stop."""
        if self._pending and now - self._pending_since >= ESCAPE_WAIT:
            self._pending.clear()
            return [Key.STOP]
        return []


def _decode(data: bytes) -> tuple[Key, int]:
    """The first key in ``data`` and how many bytes it took (0: more bytes are needed)."""
    if data[0] != _ESC:
        return _LETTERS.get(data[:1].lower(), Key.STOP), 1
    if len(data) < 2:
        return Key.STOP, 0
    if data[1:2] not in (b"[", b"O"):
        return Key.STOP, 1  # Escape, then the next byte is a key of its own
    for end in range(2, len(data)):
        if 0x40 <= data[end] <= 0x7E:  # the final byte of a control sequence
            final = data[end : end + 1]
            return (_ARROWS.get(final, Key.STOP) if end == 2 else Key.STOP), end + 1
    return Key.STOP, 0


@dataclass
class Teleop:
    """Keys to a body velocity (v in m/s, omega in rad/s, REP 103), held as long as key events keep coming."""

    speed: float
    turn_rate: float
    first_hold: float = FIRST_HOLD
    repeat_hold: float = REPEAT_HOLD
    motion: Key | None = None
    quit: bool = False
    _until: float = 0.0

    def key(self, key: Key, now: float) -> None:
        if key in (Key.STOP, Key.QUIT):
            self.motion = None
            self.quit = self.quit or key is Key.QUIT
            return
        hold = self.repeat_hold if key is self.motion and now < self._until else self.first_hold
        self.motion = key
        self._until = now + hold

    def command(self, now: float) -> tuple[float, float]:
        if self.motion is not None and now >= self._until:
            self.motion = None  # the key was let go (no repeat came)
        if self.motion is None or self.quit:
            return 0.0, 0.0
        return {
            Key.FORWARD: (self.speed, 0.0),
            Key.BACKWARD: (-self.speed, 0.0),
            Key.LEFT: (0.0, self.turn_rate),
            Key.RIGHT: (0.0, -self.turn_rate),
        }[self.motion]
