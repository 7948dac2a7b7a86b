"""The compact particles message: what the loop publishes and records, and what the viewer decodes."""

from __future__ import annotations

import json

import numpy as np
import pytest

from antnav.hil.state import PARTICLE_ENCODING, particles_from_message, particles_message


def test_particles_round_trip_through_json_within_float32() -> None:
    rng = np.random.default_rng(3)
    particles = np.column_stack([rng.uniform(0, 12, 500), rng.uniform(0, 9, 500), rng.uniform(-np.pi, np.pi, 500)])
    weights = rng.random(500)
    message = json.loads(json.dumps(particles_message(7.25, particles, weights)))
    assert message["count"] == 500 and message["encoding"] == PARTICLE_ENCODING and message["robot_time"] == 7.25
    decoded, decoded_weights = particles_from_message(message)
    assert np.max(np.abs(decoded - particles)) < 1e-6  # float32 on a 12 m map: under a micrometre
    np.testing.assert_allclose(decoded_weights, weights / weights.sum(), rtol=1e-6)
    assert particles_from_message(particles_message(0.0, particles, None))[1] is None


def test_particles_message_is_far_smaller_than_json_numbers() -> None:
    particles = np.random.default_rng(0).normal(size=(1000, 3))
    compact = len(json.dumps(particles_message(0.0, particles, np.ones(1000))))
    as_lists = len(json.dumps({"x": particles.tolist(), "weight": np.ones(1000).tolist()}))
    assert compact < 0.5 * as_lists


@pytest.mark.parametrize(
    ("change", "complaint"),
    [
        ({"encoding": None}, "not an antnav particles message"),
        ({"count": 4}, "has 3 values, count says 4"),
        ({"y": "%%%"}, "column 'y' is missing or not base64"),
        ({"theta": None}, "column 'theta' is missing or not base64"),
    ],
)
def test_malformed_particles_message_is_named(change: dict, complaint: str) -> None:
    message = {**particles_message(1.0, np.zeros((3, 3)), None), **change}
    with pytest.raises(ValueError, match=complaint):
        particles_from_message(message)


def test_foreign_message_is_rejected() -> None:
    with pytest.raises(ValueError, match="not an antnav particles message"):
        particles_from_message({"x": [1.0], "y": [2.0], "theta": [0.0]})
    with pytest.raises(ValueError, match="not an antnav particles message"):
        particles_from_message([1, 2, 3])
