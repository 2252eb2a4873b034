"""Bar courses: the drawn distribution, the checks that name a bad bar, the inverse
kinematics of a gap, and the MJCF built on a course."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from brachx.robot import course, mjcf
from brachx.robot.config import ConfigError, default_robot


def test_drawn_courses_follow_their_ranges_and_seed():
    spec = course.CourseSpec(handholds=12, gap_min=0.32, gap_max=0.5, step_min=-0.05, step_max=0.07)
    a = course.draw_courses(spec, 64, 3)
    assert a.shape == (64, 14, 2)
    np.testing.assert_array_equal(a, course.draw_courses(spec, 64, 3))
    assert not np.array_equal(a, course.draw_courses(spec, 64, 4))
    row = course.row_course(default_robot(), 0)
    np.testing.assert_allclose(a[:, :2], np.broadcast_to(row, (64, 2, 2)))  # the row's start
    off = np.concatenate([course.gaps(c)[1:] for c in a])
    assert off[:, 0].min() >= 0.32 and off[:, 0].max() <= 0.5
    assert off[:, 1].min() >= -0.05 and off[:, 1].max() <= 0.07
    # the draws fill their ranges (64 x 12 uniform draws)
    assert off[:, 0].max() - off[:, 0].min() > 0.16 and off[:, 1].max() - off[:, 1].min() > 0.1


@pytest.mark.parametrize(
    "bars, words",
    [
        ([[0, 1.6], [0.4, 1.6], [0.4, 1.6]], "bar 2 at (0.4000, 1.6000) m overlaps bar 1"),
        ([[0, 1.6], [0.4, 1.6], [1.0, 1.6]], "bar 2 at (1.0000, 1.6000) m is out of reach"),
        ([[0, 1.6], [0.4, 1.6], [0.2, 1.6]], "bar 2 at (0.2000, 1.6000) m is not ahead of bar 1"),
        ([[0, 1.6], [0.4, 1.6], [0.48, 1.6]], "bar 2 at (0.4800, 1.6000) m is too close"),
        ([[0, 1.6], [0.4, float("nan")], [0.8, 1.6]], "bar 1 at [0.4, nan] is not finite"),
        ([[0, 1.0], [0.4, 0.95], [0.8, 0.88]], "bar 2 at height 0.8800 m hangs the robot"),
        ([[0, 1.6], [0.4, 1.6]], "must be a (B >= 3, 2) array"),
    ],
)
def test_a_bad_course_names_its_bar_and_values(bars, words):
    with pytest.raises(ConfigError, match=None) as err:
        course.check_course(np.array(bars, float), name="c")
    assert words in str(err.value) and str(err.value).startswith("c")


def test_inverted_or_empty_ranges_are_refused():
    with pytest.raises(ConfigError, match="gap range"):
        course.CourseSpec(gap_min=0.5, gap_max=0.4).validate()
    with pytest.raises(ConfigError, match="step range"):
        course.CourseSpec(step_min=0.1, step_max=-0.1).validate()
    with pytest.raises(ConfigError, match="handholds"):
        course.CourseSpec(handholds=0).validate()
    with pytest.raises(ConfigError, match="CourseSpec.gap_max/step_min/step_max: .* beyond"):
        course.draw_courses(course.CourseSpec(gap_min=0.55, gap_max=0.7), 4, 0)


@settings(max_examples=60, deadline=None)
@given(
    l1=st.floats(0.2, 0.4),
    l2=st.floats(0.2, 0.4),
    frac=st.floats(0.3, 0.97),
    pitch=st.floats(-0.6, 0.6),
)
def test_reach_posture_puts_the_hand_on_the_bar(l1, l2, frac, pitch):
    d = max(frac * (l1 + l2), abs(l1 - l2) + 1e-3)
    dx, dz = d * math.cos(pitch), d * math.sin(pitch)
    q1, q2 = course.reach_posture(l1, l2, dx, dz)
    hand = (l1 * math.sin(q1) + l2 * math.sin(q1 + q2), -l1 * math.cos(q1) - l2 * math.cos(q1 + q2))
    assert hand == pytest.approx((dx, dz), abs=1e-9)
    assert q2 >= 0  # elbow down
    assert float(course.reach_elbow(l1, l2, dx, dz)) == pytest.approx(q2, abs=1e-5)  # JAX's
    # seen from the other hand, the same posture puts the old pivot at (-dx, -dz)
    p1, p2 = course.swapped_frame((q1, q2))
    back = (l2 * math.sin(p1) + l1 * math.sin(p1 + p2), -l2 * math.cos(p1) - l1 * math.cos(p1 + p2))
    assert back == pytest.approx((-dx, -dz), abs=1e-9)


def test_the_row_is_a_course_and_the_paper_postures_are_its_inverse_kinematics():
    cfg = default_robot()
    q = course.reach_posture(cfg.link_length1, cfg.link_length2, cfg.spacing, 0.0)
    assert np.degrees(q) == pytest.approx((45.0, 90.0))
    assert course.swapped_frame(q) == pytest.approx(mjcf.start_posture(cfg))
    row = course.row_course(cfg)
    np.testing.assert_allclose(row, mjcf.bar_positions(cfg))
    assert mjcf.mjcf_xml(cfg, row) != ""  # a row passes the course checks


def test_the_mjcf_on_a_course_puts_every_bar_where_the_course_says():
    spec = course.CourseSpec(handholds=5)
    bars = course.draw_courses(spec, 1, 9)[0]
    m = mjcf.build_full_model(default_robot(), bars)
    got = np.array([m.geom(f"bar{k}").pos[[0, 2]] for k in range(len(bars))])
    np.testing.assert_allclose(got, bars, atol=1e-9)
    with pytest.raises(ConfigError, match="bar 3"):
        bad = bars.copy()
        bad[3] = bad[2]
        mjcf.mjcf_xml(default_robot(), bad)


def test_a_flight_gap_is_refused_unless_flights_are_allowed():
    cfg = default_robot()
    h, s = cfg.bar_height, cfg.spacing
    bars = np.array([[-s, h], [0.0, h], [0.75, h], [0.75 + s, h]])
    with pytest.raises(ConfigError, match="bar 2 at .* is out of reach"):
        course.check_course(bars, cfg)
    np.testing.assert_array_equal(course.check_course(bars, cfg, flight=True), bars)
    far = course.FLIGHT_REACH * (cfg.link_length1 + cfg.link_length2)
    bars[2:, 0] += far - 0.75 + 0.01
    with pytest.raises(ConfigError, match=f"bar 2 at .* is beyond any flight.* = {far:.4f} m"):
        course.check_course(bars, cfg, flight=True)


def _hand(l1: float, l2: float, q) -> tuple[float, float]:
    """The swinging grasp point (x, z) from the holding bar of links l1 (holding), l2 [m]."""
    x = l1 * math.sin(q[0]) + l2 * math.sin(q[0] + q[1])
    return (x, -l1 * math.cos(q[0]) - l2 * math.cos(q[0] + q[1]))


def test_drawn_swings_start_where_the_last_catch_left_the_robot():
    spec = course.CourseSpec(gap_min=0.32, gap_max=0.5, step_min=-0.05, step_max=0.07)
    rng = np.random.default_rng(0)
    lengths = 0.3 + rng.uniform(-0.03, 0.03, (400, 2))
    firsts = rng.uniform(-1.0, 1.0, (400, 2))
    s = course.draw_swings(spec, lengths, firsts, seed=4, first_fraction=0.25)
    assert s.start.shape == s.bar.shape == (400, 2) and s.first.shape == (400,)
    assert 0.18 < s.first.mean() < 0.32  # about the share asked for
    assert np.all((s.bar[:, 0] >= 0.32) & (s.bar[:, 0] <= 0.5))
    assert np.all((s.bar[:, 1] >= -0.05) & (s.bar[:, 1] <= 0.07))
    np.testing.assert_array_equal(s.start[s.first], firsts[s.first])
    later = np.flatnonzero(~s.first)
    for i in later:
        # the released hand starts on the bar before: behind and within the drawn ranges
        dx, dz = _hand(lengths[i, 0], lengths[i, 1], s.start[i])
        assert 0.32 - 1e-9 <= -dx <= 0.5 + 1e-9 and -0.05 - 1e-9 <= -dz <= 0.07 + 1e-9
    assert len({tuple(np.round(s.start[i], 6)) for i in later}) == later.size  # not copies
    again = course.draw_swings(spec, lengths, firsts, seed=4)
    np.testing.assert_array_equal(again.bar, s.bar)
    assert not np.allclose(course.draw_swings(spec, lengths, firsts, seed=5).bar, s.bar)
    with pytest.raises(ConfigError, match="first_fraction = 1.5"):
        course.draw_swings(spec, lengths, firsts, seed=4, first_fraction=1.5)
    with pytest.raises(ConfigError, match="CourseSpec.gap_max/step_min/step_max: .* beyond"):
        course.draw_swings(course.CourseSpec(gap_min=0.55, gap_max=0.7), lengths, firsts, 0)
