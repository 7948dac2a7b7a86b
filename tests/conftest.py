"""Test-wide settings."""

from __future__ import annotations

from hypothesis import settings

# No per-example deadline anywhere: on a loaded 2-core machine one example can take seconds of wall time
# (a stalled VM, other test processes), and a deadline would turn that into a failure of correct code.
settings.register_profile("antnav", deadline=None)
settings.load_profile("antnav")
