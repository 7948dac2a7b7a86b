"""Test-wide settings and shared fixtures.

Every test gets a runtime folder of its own for the loop registry: loops register where they listen in
$XDG_RUNTIME_DIR/antnav/ (antnav.transport.discovery) and refuse a robot id that a live loop holds there;
tests of other checkouts may run loops on this machine at the same time, so no test may share that folder
with them (subprocesses inherit the variable).
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jsonschema
import pytest
from hypothesis import settings
from mcap_protobuf.decoder import DecoderFactory

from antnav.transport.zenoh_bus import free_tcp_endpoint

# No per-example deadline anywhere: on a loaded 2-core machine one example can take seconds of wall time
# (a stalled VM, other test processes), and a deadline would turn that into a failure of correct code.
settings.register_profile("antnav", deadline=None)
settings.load_profile("antnav")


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


@pytest.fixture
def validate_message() -> Callable[[Any, Any, bytes], None]:
    """``validate(schema, channel, data)``: an MCAP message conforms to the schema registered for its channel.

    antnav's JSON topics validate against their JSON schema; the foxglove.* topics (protobuf) decode with
    their schema's descriptors to a message of the schema's name that re-encodes to the same bytes.
    """
    protobuf = DecoderFactory()

    def validate(schema: Any, channel: Any, data: bytes) -> None:
        if schema.name.startswith("foxglove."):
            assert schema.encoding == channel.message_encoding == "protobuf"
            decoded = protobuf.decoder_for("protobuf", schema)(data)
            assert decoded.DESCRIPTOR.full_name == schema.name
            assert decoded.SerializeToString() == data  # nothing the schema does not describe
        else:
            assert schema.encoding == "jsonschema" and channel.message_encoding == "json"
            jsonschema.validate(json.loads(data), json.loads(schema.data))

    return validate


@pytest.fixture
def format2_log() -> Path:
    """A log of format 2 (foxglove.* topics as JSON with copied JSON schemas), written before antnav used
    foxglove-sdk's types: a simulated robot (seed 3) localized by global-mcl with 20 particles for 4 robot
    seconds, so it is small and has an estimate on every tick."""
    return Path(__file__).parent / "data" / "format2-run.mcap"


@pytest.fixture
def bench_json(capsys):
    """Run `antnav bench localization ARGS --json` in this process and return its JSON document."""
    from antnav.cli.main import main

    def run(*args: str):
        code = main(["bench", "localization", *args, "--json"])
        out = capsys.readouterr().out
        assert code == 0
        return json.loads(out)

    return run
