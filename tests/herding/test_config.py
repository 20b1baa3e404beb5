"""TaskConfig: presets, validation with clear messages, round trips."""

from __future__ import annotations

import pytest

from herding.config import PRESETS, ConfigError, TaskConfig, preset


def test_presets_are_valid_and_distinct():
    assert set(PRESETS) >= {"paper", "lab-2020", "pnas-exp1"}
    assert preset("paper").n_targets == 4
    assert preset("lab-2020").field_width == 1.9
    assert preset("lab-2020").success_hold_s == 15.0
    assert preset("pnas-exp1").n_targets == 7
    assert preset("pnas-exp1").spawn_layout == "hexagon"


def test_paper_values_match_model():
    c = preset("paper")
    assert (c.dt, c.field_width, c.field_height) == (0.02, 1.8, 1.0)
    assert c.trial_frames == 4500 and c.success_frames == 500
    assert c.inside_radius == pytest.approx(0.096 + 0.0125)
    assert c.target_max_speed == pytest.approx(7 * 0.0125)
    assert c.rolling_factor == pytest.approx(5 / 7)


def test_round_trip_dict():
    c = preset("pnas-exp1")
    assert TaskConfig.from_dict(c.to_dict()) == c


@pytest.mark.parametrize(
    ("changes", "needle"),
    [
        ({"target_diameter": -0.025}, "target_diameter=-0.025"),
        ({"region_radius": 0.0}, "region_radius=0.0"),
        ({"n_targets": 9}, "n_targets=9"),
        ({"n_targets": 1}, "n_targets=1"),
        ({"dt": float("nan")}, "dt=nan"),
        ({"inside_rule": "middle"}, "inside_rule='middle'"),
        ({"contact_model": "bouncy"}, "contact_model='bouncy'"),
        ({"spawn_half_x": 5.0}, "spawn_half_x=5.0"),
        ({"success_hold_s": -1.0}, "success_hold_s=-1.0"),
        ({"n_targets": "4"}, "n_targets='4'"),
    ],
)
def test_invalid_values_name_field_and_value(changes, needle):
    with pytest.raises(ConfigError) as err:
        preset("paper", **changes)
    assert needle in str(err.value)


def test_too_many_targets_for_spawn_area():
    with pytest.raises(ConfigError, match=r"n_targets=7.*fit in the spawn area"):
        preset("paper", spawn_half_x=0.0, spawn_half_y=0.02, n_targets=7)


def test_unknown_preset_and_field():
    with pytest.raises(ConfigError, match=r"unknown preset 'papers'.*lab-2020"):
        preset("papers")
    with pytest.raises(ConfigError, match=r"unknown config field.*radius"):
        preset("paper", radius=1.0)
    with pytest.raises(ConfigError, match="must be a mapping"):
        TaskConfig.from_dict([1, 2])
