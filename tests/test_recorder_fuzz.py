"""Damaged logs: reading one gives a RunLog (messages up to the damage) or a one-line LogFormatError, and
rebuilding its localizer recipe gives a recipe or a one-line SettingsError; never another exception."""

from __future__ import annotations

import pytest
from google.protobuf.message import Message
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from antnav.hil.foxglove import LogLevel
from antnav.hil.recorder import LogFormatError, Recorder, RunLog, read_run
from antnav.hil.runtime import RunRecipe, SettingsError, recipe_from_run_info, run_info
from antnav.localization.boundary_map import load_map
from antnav.localization.config import config_to_dict, make_config


@pytest.fixture(scope="module")
def log_bytes(tmp_path_factory) -> bytes:
    """A small complete antnav log: metadata, the boundary, truths, particles and events in a few chunks."""
    boundary = load_map("paper-map-1")
    params = config_to_dict(make_config("antnav", map_name=boundary.name))
    info = run_info(boundary, method="antnav", overrides=[], params=params, seed=3, sensor_offset=(0.3, 0.0))
    path = tmp_path_factory.mktemp("log") / "run.mcap"
    with Recorder(path, info, boundary, flush_interval=0.0) as rec:  # a chunk per flush: many records to hit
        for i in range(30):
            rec.truth(0.05 * i, (1.0 + 0.01 * i, 2.0, 0.1))
            rec.log(0.05 * i, LogLevel.Info, f"event {i}")
            if i % 10 == 0:
                rec.particles(0.05 * i, [[1.0, 2.0, 0.1]] * 5, None)
    data = path.read_bytes()
    assert isinstance(recipe_from_run_info(read_run(path).metadata), RunRecipe)  # the undamaged log is good
    return data


def _read_and_rebuild(path) -> None:
    try:
        log = read_run(path)
    except LogFormatError as exc:
        assert str(exc) and "\n" not in str(exc)
        return
    assert isinstance(log, RunLog)
    # JSON messages are objects; foxglove.* ones protobuf messages; an encoding antnav does not write stays bytes
    assert all(isinstance(m, dict | Message | bytes) for topic in log.messages.values() for _, m in topic)
    try:
        recipe_from_run_info(log.metadata)
    except SettingsError as exc:
        assert str(exc) and "\n" not in str(exc)


damage = st.lists(st.tuples(st.floats(0.0, 1.0, exclude_max=True), st.integers(1, 255)), min_size=1, max_size=4)


@settings(deadline=None, max_examples=150, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(damage=damage, cut=st.one_of(st.none(), st.floats(0.0, 1.0)))
def test_fuzz_flipped_and_cut_bytes_give_a_log_or_a_one_line_error(log_bytes, tmp_path_factory, damage, cut):
    data = bytearray(log_bytes)
    for where, xor in damage:
        data[int(where * len(data))] ^= xor
    if cut is not None:
        data = data[: int(cut * len(data))]
    path = tmp_path_factory.mktemp("damaged") / "run.mcap"
    path.write_bytes(bytes(data))
    _read_and_rebuild(path)


@settings(deadline=None, max_examples=100, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.binary(max_size=300), keep_magic=st.booleans())
def test_fuzz_arbitrary_bytes_give_a_log_or_a_one_line_error(log_bytes, tmp_path_factory, data, keep_magic):
    path = tmp_path_factory.mktemp("random") / "run.mcap"
    path.write_bytes((log_bytes[:8] if keep_magic else b"") + data)
    _read_and_rebuild(path)


@settings(deadline=None, max_examples=150)
@given(
    st.dictionaries(
        st.sampled_from(["map_geojson", "params", "seed", "sensor_offset", "map_name", "method"]),
        st.recursive(
            st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=5),
            lambda children: (
                st.lists(children, max_size=4) | st.dictionaries(st.text(max_size=6), children, max_size=4)
            ),
            max_leaves=20,
        ),
    )
)
def test_fuzz_damaged_metadata_values_give_a_recipe_or_a_one_line_error(values):
    boundary = load_map("paper-map-1")
    info = run_info(boundary, method="antnav", overrides=[], params={"method": "antnav"}, seed=0, sensor_offset=(0, 0))
    info.update(values)
    try:
        recipe_from_run_info(info)
    except SettingsError as exc:
        assert str(exc) and "\n" not in str(exc)
