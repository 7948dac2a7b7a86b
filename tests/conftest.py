"""Fixtures shared by several test files."""

from __future__ import annotations

import json

import pytest

from antnav.cli.main import main


@pytest.fixture
def bench_json(capsys):
    """Run `antnav bench localization ARGS --json` in this process and return its JSON document."""

    def run(*args: str):
        code = main(["bench", "localization", *args, "--json"])
        out = capsys.readouterr().out
        assert code == 0
        return json.loads(out)

    return run
