"""Bad model settings raise errors that name the field and the value."""

from __future__ import annotations

import pytest

from brachx.robot.config import ConfigError, default_robot


@pytest.mark.parametrize(
    "changes, words",
    [
        (dict(bar_radius=-0.01), ["bar_radius", "-0.01"]),
        (dict(link_mass1=0.0), ["link_mass1", "0.0"]),
        (dict(bar_spacing=0.7), ["bar_spacing", "0.7", "reach"]),
        (dict(bar_count=2), ["bar_count", "2"]),
        (dict(first_bar=0), ["first_bar", "0"]),
        (dict(bar_radius=0.05), ["bar_radius", "0.05"]),
        (dict(timestep=float("nan")), ["timestep", "nan"]),
        (dict(bar_count=6.5), ["bar_count", "6.5"]),
        (dict(link_length2="0.3"), ["link_length2", "'0.3'"]),
        (dict(elbow_range_deg=200.0), ["elbow_range_deg", "200"]),
        (dict(bar_height=0.5), ["bar_height", "0.5"]),
        (dict(contact_timeconst=0.003), ["contact_timeconst", "0.003", "2 x timestep"]),
        (dict(timestep=0.004), ["contact_timeconst", "0.004", "0.008"]),
    ],
)
def test_invalid_values_are_named(changes, words):
    with pytest.raises(ConfigError) as err:
        default_robot().replace(**changes)
    for w in words:
        assert w in str(err.value), (w, str(err.value))


def test_unknown_field():
    with pytest.raises(ConfigError, match="bar_radiuss"):
        default_robot().replace(bar_radiuss=0.02)


def test_valid_override_is_kept():
    cfg = default_robot().replace(bar_radius=0.025, bar_count=8)
    assert cfg.bar_radius == 0.025 and cfg.bar_count == 8
