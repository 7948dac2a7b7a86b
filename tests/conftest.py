"""Shared test setup: every test gets a runtime folder of its own for the loop registry.

Loops register where they listen in $XDG_RUNTIME_DIR/antnav/ (antnav.hil.discovery) and refuse a robot
id that a live loop holds there; tests of other checkouts may run loops on this machine at the same time,
so no test may share that folder with them (subprocesses inherit the variable).
"""

from __future__ import annotations

import json

import pytest

from antnav.hil.zenoh_bus import free_tcp_endpoint


@pytest.fixture(autouse=True)
def private_runtime_dir(tmp_path_factory, monkeypatch):
    folder = tmp_path_factory.mktemp("xdg-runtime")
    folder.chmod(0o700)
    monkeypatch.setenv("XDG_RUNTIME_DIR", str(folder))
    return folder


@pytest.fixture
def peer_config_file(tmp_path):
    """Write a standard Zenoh config file: a closed peer on a free loopback port that connects to ``endpoint``."""

    def write(endpoint: str, name: str = "peer.json5"):
        path = tmp_path / name
        config = {
            "mode": "peer",
            "connect": {"endpoints": [endpoint]},
            "listen": {"endpoints": [free_tcp_endpoint()]},
            "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        }
        path.write_text(json.dumps(config))
        return path

    return write
