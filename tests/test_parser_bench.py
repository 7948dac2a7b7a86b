"""Throughput of the stream-frame parser on the stream the driver requests (run with --benchmark-enable).

Required: >= 50,000 frames/s, so that parsing is never the bottleneck (the robot sends 66.7 frames/s;
the mock at --speed 20 about 1,300).
"""

from __future__ import annotations

import random

import pytest

from antnav.driver.create2 import LOOP_PACKETS
from antnav.driver.oi.codec import encode_stream_frame
from antnav.driver.oi.spec import PACKETS
from antnav.driver.oi.stream import StreamParser

FRAMES = 5_000


def _stream() -> list[bytes]:
    rng = random.Random(0)
    return [
        encode_stream_frame(LOOP_PACKETS, {pid: rng.randint(spec.low, spec.high) for pid, spec in PACKETS.items()})
        for _ in range(FRAMES)
    ]


@pytest.mark.parametrize("chunking", ["one frame per read", "4 KiB reads"])
def test_parser_throughput(benchmark, chunking):
    frames = _stream()
    if chunking == "one frame per read":
        reads = frames
    else:
        data = b"".join(frames)
        reads = [data[i : i + 4096] for i in range(0, len(data), 4096)]

    def parse_all() -> int:
        parser = StreamParser(LOOP_PACKETS)
        return sum(len(parser.feed(chunk)) for chunk in reads)

    assert benchmark(parse_all) == FRAMES
    if benchmark.stats:  # absent when benchmarks are disabled
        benchmark.extra_info["frames_per_second"] = round(FRAMES / benchmark.stats["mean"])
