"""Per-episode PD plans (brachx.control.plans): the end points of both hands' plans."""

from __future__ import annotations

import numpy as np
import pytest

from brachx import trajopt
from brachx.control import plans
from brachx.robot import mjcf
from brachx.robot.config import default_robot
from brachx.robot.perturb import sample_robots, start_angles, swapped


def _hand(q: np.ndarray, l1: float, l2: float) -> np.ndarray:
    """Swinging wrist (x, z) relative to the holding one, angles from the downward vertical."""
    a, b = q[0], q[0] + q[1]
    return np.array([l1 * np.sin(a) + l2 * np.sin(b), -l1 * np.cos(a) - l2 * np.cos(b)])


@pytest.fixture(scope="module")
def planned():
    cfgs, q0, _ = sample_robots(2, 1.0, 3, default_robot())
    # default sizes: the same compiled solvers as the fine-tune job's and the demo's plans
    refs, conv, timings = plans.plan_references(cfgs, q0)
    return cfgs, q0, refs, conv, timings


def test_each_robot_gets_a_plan_per_holding_hand_from_its_start_to_the_next_bar(planned):
    cfgs, q0, refs, conv, timings = planned
    assert conv.shape == (2, 2) and conv.all()
    n = trajopt.DEFAULT_NUM_NODES
    assert refs.x.shape == (2, 2, n, 4) and refs.u.shape == (2, 2, n, 1)
    x = np.asarray(refs.x, np.float64)
    for i, cfg in enumerate(cfgs):
        for parity, robot in enumerate((cfg, swapped(cfg))):
            first, last = x[i, parity, 0], x[i, parity, -1]
            # parity 0 starts where the episode starts; parity 1 (hand B holding, the links
            # swapped) at rest in the swapped robot's own start posture
            start = q0[i] if parity == 0 else start_angles(robot)
            np.testing.assert_allclose(first[:2], start, atol=1e-5)
            np.testing.assert_allclose(last[:2], mjcf.target_posture(robot), atol=1e-5)
            np.testing.assert_allclose(first[2:], 0.0, atol=1e-5)
            np.testing.assert_allclose(last[2:], 0.0, atol=1e-5)
            # at the end the swinging wrist is on the next bar, one spacing ahead, level
            hand = _hand(last[:2], robot.link_length1, robot.link_length2)
            np.testing.assert_allclose(hand, [cfg.spacing, 0.0], atol=1e-4)
        # perturbed links: the two hands' plans differ, and the swap is not a relabelling
        assert cfg.link_length1 != pytest.approx(cfg.link_length2, abs=1e-4)
        assert np.abs(x[i, 0, -1, :2] - x[i, 1, -1, :2]).max() > 1e-3
    assert timings["per_trajectory_ms"] > 0 and timings["chunk"] == 4.0


def test_nominal_plans_stand_in_for_solved_ones_with_the_same_types(planned):
    """The Runner compiles a PD cell's rollout from nominal plans while the real ones solve
    (:meth:`brachx.eval.runner.Runner.prepare`): the executable serves the solved plans only
    if both have one pytree structure and the same leaf types (shape, dtype, weak type)."""
    import jax

    from brachx.control import pd

    refs = planned[2]
    stand_in = plans.nominal_references(pd.load_reference(), 2)
    assert jax.tree.structure(stand_in) == jax.tree.structure(refs)
    assert [jax.typeof(a) for a in jax.tree.leaves(stand_in)] == [
        jax.typeof(a) for a in jax.tree.leaves(refs)
    ]
