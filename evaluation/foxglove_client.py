"""A small Foxglove WebSocket client, to check and measure the live server as the Foxglove app would use it.

It speaks the ``foxglove.websocket.v1`` protocol, which foxglove-sdk's server accepts only under its new
name ``foxglove.sdk.v1`` (the same messages; an old viewer offering only the old name gets HTTP 400), so it
offers both names. It does what the app does first: read the advertised channels, subscribe, receive
message data.
``python -m antnav.evaluation.foxglove_client ws://127.0.0.1:8765`` subscribes to every channel, counts what
arrives until SIGTERM or Ctrl-C and prints the counts per topic as JSON (the loop bench runs it as the
connected client). Needs the ``websockets`` package (``pip install antnav[test]``).
"""

from __future__ import annotations

import base64
import contextlib
import json
import signal
import struct
import time
from collections.abc import Iterable
from typing import Any

import click
from mcap.records import Schema
from mcap_protobuf.decoder import DecoderFactory
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import ClientConnection, connect

#: The protocol's names, newest first: the server picks the one it speaks.
SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]
#: Binary server message opcode of message data: u8 opcode, u32 subscription id, u64 log time, payload.
MESSAGE_DATA = 0x01
_HEADER = struct.Struct("<BIQ")


class FoxgloveClient:
    """One connection: ``channels`` holds the advertised channels by topic, kept up to date while receiving."""

    def __init__(self, url: str, timeout: float = 10.0) -> None:
        self._stack = contextlib.ExitStack()
        self.ws: ClientConnection = self._stack.enter_context(
            connect(url, subprotocols=SUBPROTOCOLS, open_timeout=timeout, max_size=None)
        )
        self.server_info: dict[str, Any] = {}
        self.channels: dict[str, dict[str, Any]] = {}
        self._topics: dict[int, str] = {}  # subscription id -> topic
        self._decoders = DecoderFactory()

    def wait_for_channels(self, topics: Iterable[str], timeout: float = 10.0) -> None:
        """Receive until every topic in ``topics`` is advertised (TimeoutError otherwise)."""
        wanted = set(topics)
        deadline = time.monotonic() + timeout
        while not wanted <= set(self.channels):
            if self.receive(max(0.0, deadline - time.monotonic())) is None and time.monotonic() >= deadline:
                raise TimeoutError(f"not advertised within {timeout} s: {sorted(wanted - set(self.channels))}")

    def subscribe(self, topics: Iterable[str]) -> None:
        subscriptions = []
        for topic in topics:
            subscription_id = len(self._topics) + 1
            self._topics[subscription_id] = topic
            subscriptions.append({"id": subscription_id, "channelId": self.channels[topic]["id"]})
        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subscriptions}))

    def receive(self, timeout: float | None) -> tuple[str, int, bytes] | None:
        """The next message data as (topic, log time, payload); None for a control message or after ``timeout``."""
        try:
            frame = self.ws.recv(timeout)
        except TimeoutError:
            return None
        if isinstance(frame, str):
            message = json.loads(frame)
            if message.get("op") == "serverInfo":
                self.server_info = message
            elif message.get("op") == "advertise":
                self.channels.update({c["topic"]: c for c in message["channels"]})
            return None
        opcode, subscription_id, log_time = _HEADER.unpack_from(frame)
        if opcode != MESSAGE_DATA:
            return None
        return self._topics[subscription_id], log_time, bytes(frame[_HEADER.size :])

    def decode(self, topic: str, payload: bytes) -> Any:
        """A payload as the app decodes it: JSON to a dict, protobuf with the advertised schema."""
        channel = self.channels[topic]
        if channel["encoding"] == "json":
            return json.loads(payload)
        data = base64.b64decode(channel["schema"])
        schema = Schema(id=channel["id"], name=channel["schemaName"], encoding=channel["schemaEncoding"], data=data)
        return self._decoders.decoder_for(channel["encoding"], schema)(payload)

    def close(self) -> None:
        self._stack.close()

    def __enter__(self) -> FoxgloveClient:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()


def _interrupt(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt


@click.command()
@click.argument("url")
@click.option(
    "--wait", type=float, default=10.0, show_default=True, help="Seconds to wait for the connection and channels."
)
def main(url: str, wait: float) -> None:
    """Subscribe to every channel of the Foxglove live server at URL (ws://HOST:PORT) and count messages until
    stopped (SIGTERM or Ctrl-C): one JSON line when subscribed, one with the counts at the end."""
    signal.signal(signal.SIGTERM, _interrupt)
    counts: dict[str, int] = {}
    with FoxgloveClient(url, timeout=wait) as client:
        deadline = time.monotonic() + wait
        while not client.channels:  # advertised right after serverInfo
            if time.monotonic() > deadline:
                raise click.ClickException(f"{url} advertised no channels within {wait:g} s")
            client.receive(0.1)
        client.subscribe(client.channels)
        print(json.dumps({"subscribed": sorted(client.channels)}), flush=True)
        with contextlib.suppress(KeyboardInterrupt, ConnectionClosed):  # stopped, or the server went away
            while True:
                message = client.receive(1.0)
                if message is not None:
                    counts[message[0]] = counts.get(message[0], 0) + 1
    print(json.dumps({"received": counts}), flush=True)


if __name__ == "__main__":
    main(prog_name="python -m antnav.evaluation.foxglove_client")
