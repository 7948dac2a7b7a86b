"""Shared test setup: every test gets a runtime folder of its own for the loop registry.

Loops register where they listen in $XDG_RUNTIME_DIR/antnav/ (antnav.hil.discovery) and refuse a robot
id that a live loop holds there; tests of other checkouts may run loops on this machine at the same time,
so no test may share that folder with them (subprocesses inherit the variable).
"""

from __future__ import annotations

import pytest


@pytest.fixture(autouse=True)
def private_runtime_dir(tmp_path_factory, monkeypatch):
    folder = tmp_path_factory.mktemp("xdg-runtime")
    folder.chmod(0o700)
    monkeypatch.setenv("XDG_RUNTIME_DIR", str(folder))
    return folder
