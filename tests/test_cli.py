"""The console script: help everywhere, one-line errors with exit status 2."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from antnav.cli.main import SUBCOMMANDS, main


def test_maps_lists_shipped_maps(capsys):
    assert main(["maps"]) == 0
    out = capsys.readouterr().out
    assert "paper-map-1" in out and "paper-map-2" in out


@pytest.mark.parametrize("cmd", ["", *SUBCOMMANDS, "maps"])
def test_help_works_for_every_subcommand(cmd, capsys):
    args = [cmd, "--help"] if cmd else ["--help"]
    assert main(args) == 0
    assert "Usage:" in capsys.readouterr().out


def test_unknown_command_is_one_line_exit_2(capsys):
    assert main(["no-such-command"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no-such-command" in err[0]


def test_console_script_runs_as_a_process():
    proc = subprocess.run([sys.executable, "-m", "antnav.cli.main", "maps"], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0 and "paper-map-1" in proc.stdout


@pytest.mark.parametrize("crs_first", [True, False])
def test_map_crs_applies_to_the_map_whatever_the_option_order(tmp_path, crs_first):
    from antnav.cli.run import command as run_command

    ring = [[8.5417, 47.3769], [8.5422, 47.3769], [8.5422, 47.3772], [8.5417, 47.3772], [8.5417, 47.3769]]
    path = tmp_path / "garden.geojson"
    path.write_text(json.dumps({"type": "Polygon", "coordinates": [ring]}))
    crs, where = ["--map-crs", "wgs84"], ["--map", str(path)]
    args = [*(crs + where if crs_first else where + crs), "--port", "socket://127.0.0.1:9"]  # parsed, never opened
    ctx = run_command.make_context("run", args)  # parses and converts every option, runs nothing
    boundary = ctx.params["boundary"]
    assert boundary.projection["origin"] == {"lon": pytest.approx(8.54195), "lat": pytest.approx(47.37705)}
    assert 30 < boundary.circumference < 200  # metres: a garden, not a field 0.4 mm across
