"""Course plans: each swing starts where the last catch left the robot and ends on its own
bar, and on the equal row they are the row's two plans."""

from __future__ import annotations

import numpy as np
import pytest
from jax.experimental import enable_x64

from brachx import trajopt
from brachx.control import plans
from brachx.robot import course
from brachx.robot.perturb import sample_robots, swapped


def test_on_its_row_a_perturbed_robot_gets_the_rows_two_problems_in_turn():
    cfgs, q0, _ = sample_robots(3, 1.0, 5)
    with enable_x64():
        for cfg, q in zip(cfgs, q0, strict=True):
            got = plans.course_problems(cfg, q, course.row_course(cfg, 4), 4)
            for k, p in enumerate(got):
                # even swings hang from hand A (the episode's start first, then the robot's
                # own start posture), odd ones from hand B (the swapped robot's)
                w = (
                    trajopt.swing_problem(cfg, q if k == 0 else None)
                    if k % 2 == 0
                    else trajopt.swing_problem(swapped(cfg), None)
                )
                np.testing.assert_allclose(np.asarray(p.x0), np.asarray(w.x0), atol=1e-9)
                np.testing.assert_allclose(np.asarray(p.xf), np.asarray(w.xf), atol=1e-9)


def test_every_swing_ends_on_its_bar_and_the_next_starts_there():
    bars = course.draw_courses(course.CourseSpec(handholds=5), 1, 3)[0]
    cfg = sample_robots(1, 1.0, 8)[0][0]
    q0 = sample_robots(1, 1.0, 8)[1][0]
    with enable_x64():
        probs = plans.course_problems(cfg, q0, bars, 5)
    np.testing.assert_allclose(np.asarray(probs[0].x0[:2]), q0)
    frames = (cfg, swapped(cfg))
    for k, p in enumerate(probs):
        rc = frames[k % 2]
        q = np.asarray(p.xf[:2])
        hand = (
            rc.link_length1 * np.sin(q[0]) + rc.link_length2 * np.sin(q.sum()),
            -rc.link_length1 * np.cos(q[0]) - rc.link_length2 * np.cos(q.sum()),
        )
        assert hand == pytest.approx(tuple(bars[k + 2] - bars[k + 1]), abs=1e-9)
        if k:
            want = course.swapped_frame(tuple(np.asarray(probs[k - 1].xf[:2])))
            np.testing.assert_allclose(np.asarray(p.x0[:2]), want, atol=1e-12)
        assert np.all(np.asarray(p.x0[2:]) == 0) and np.all(np.asarray(p.xf[2:]) == 0)


def test_a_course_request_is_solved_in_the_smallest_chunk_that_holds_it():
    # a few plans (a test's) in a batch of 8; a job's cells (9 plans or more) in chunks of 64
    assert [plans.course_chunk(m) for m in (1, 4, 8, 9, 64, 512)] == [8, 8, 8, 64, 64, 64]
    assert plans.COURSE_CHUNKS == tuple(sorted(plans.COURSE_CHUNKS))


def test_a_swing_that_cannot_leave_its_bar_downwards_in_time_gets_the_longer_horizon():
    """After a 0.5 m gap the robot hangs wide; folding to a 0.31 m gap in 0.8 s sweeps the
    released hand ahead at its old bar's height (it hooks there). With the departure wedge
    that swing has no 0.8 s plan and gets 1.4 s, its hand dropping off the bar first; the
    swing before keeps 0.8 s."""
    from brachx.robot import mjcf
    from brachx.robot.config import default_robot

    cfg = default_robot()
    bars = np.array([[-0.424, 1.6], [0.0, 1.6], [0.5, 1.6], [0.81, 1.6]])
    q0 = np.array([mjcf.start_posture(cfg)])
    wedge = (0.15, *trajopt.departure_side("servo")[1:])  # the measured margin and slope
    refs, conv, tim = plans.course_references([cfg], q0, bars[None], 2, (0.8, 1.4), departure=wedge)
    assert conv.all() and tim["longer"] == 1
    np.testing.assert_allclose(plans.course_swing_times(refs), [[0.8, 1.4]], atol=1e-6)
    t_d, m_d, s_d = wedge
    with enable_x64():
        p = plans.course_problems(cfg, q0[0], bars, 2, np.array([0.8, 1.4]), departure=wedge)[1]
        assert float(p.departure_time) == t_d
        x = np.asarray(refs.x[0, 1], np.float64)
        hand = np.asarray(trajopt.hand_xz(x[:, :2], p.params))
    ex, ez = (hand - hand[0]).T
    early = np.asarray(refs.t[0, 1]) <= t_d + 1e-6
    assert (ex[early] <= m_d - s_d * ez[early] + 1e-6).all()


def test_a_swing_folds_from_hands_apart_to_hands_close():
    l1 = l2 = 0.3
    posture = lambda gap: course.reach_posture(l1, l2, gap, 0.0)  # noqa: E731
    start = lambda gap: course.swapped_frame(posture(gap))  # noqa: E731
    assert plans.folds(l1, l2, start(0.5), posture(0.31))
    assert plans.folds(l1, l2, start(plans.FOLD_DISTANCE), posture(0.35))
    assert not plans.folds(l1, l2, start(0.34), posture(0.31))  # short after short
    assert not plans.folds(l1, l2, start(0.5), posture(0.36))
    assert not plans.folds(l1, l2, start(0.31), posture(0.5))


def test_the_folding_swings_of_a_cell_are_those_that_get_the_departure_wedge():
    """``course_folding`` (the swings that get ``fold_tilt_deg``) marks exactly the swings
    whose problems carry the departure wedge, robot by robot; the explicit course with a
    0.50 m gap then a 0.31 m one folds in its second swing only."""
    spec = course.CourseSpec(handholds=6)
    bars = course.draw_courses(spec, 4, 3)
    cfgs, q0, _ = sample_robots(4, 1.0, 5)
    fold = plans.course_folding(cfgs, q0, bars, 6)
    dep = (0.15, 0.005, 0.5)
    for i, cfg in enumerate(cfgs):
        probs = plans.course_problems(cfg, q0[i], bars[i], 6, departure=dep)
        assert [float(p.departure_time) > 0 for p in probs] == fold[i].tolist()
    assert fold.any() and not fold.all()
    designed = np.array([[[-0.424, 1.6], [0.0, 1.6], [0.5, 1.6], [0.81, 1.6]]])
    assert plans.course_folding(cfgs[:1], q0[:1], designed, 2).tolist() == [[False, True]]
