"""Perturbation sampling and batched MJX models of perturbed robots."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from mujoco import mjx

from brachx.robot import batch, perturb, swing_model
from brachx.robot.config import default_robot
from brachx.robot.sim import make_data

pytestmark = pytest.mark.usefixtures("float64_module")


def test_perturbations_are_seeded_and_in_range():
    s = perturb.PAPER_RANGES
    a = perturb.sample_perturbations(jax.random.key(3), 200, s)
    b = perturb.sample_perturbations(jax.random.key(3), 200, s)
    c = perturb.sample_perturbations(jax.random.key(4), 200, s)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, y)
    assert not np.array_equal(a.mass_scale, c.mass_scale)
    assert np.all(np.abs(a.mass_scale - 1) <= 0.2) and np.ptp(a.mass_scale) > 0.3
    assert np.all(np.abs(a.length_offset) <= 0.03)
    assert np.all(np.abs(a.angle_offset) <= np.radians(10) + 1e-12)
    cfg = perturb.perturbed_robot(default_robot(), a, 0)
    assert cfg.link_mass1 == pytest.approx(default_robot().link_mass1 * a.mass_scale[0, 0])
    assert cfg.spacing == pytest.approx(default_robot().spacing)


def test_batched_mjx_model_is_exact():
    pert = perturb.sample_perturbations(jax.random.key(0), 3, perturb.PAPER_RANGES)
    models = [
        swing_model.build_swing_model(perturb.perturbed_robot(default_robot(), pert, i), "rigid")
        for i in range(3)
    ]
    mx, in_axes = batch.batched_mjx_model(models)
    assert batch.check_batched_model(mx, in_axes, models, [0, 1, 2]) == 0.0
    # One vmapped step equals each robot's own mjx.step.  Both are jitted: op by op, the
    # four steps took two minutes of dispatch.
    qpos = jnp.asarray([[-0.7, -1.5], [-0.8, -1.6], [-0.6, -1.4]])
    one = lambda m, q: mjx.step(m, make_data(m, q)).qvel  # noqa: E731
    batched = jax.jit(jax.vmap(one, in_axes=(in_axes, 0)))(mx, qpos)
    own_step = jax.jit(one)
    for i, m in enumerate(models):
        own = mjx.put_model(m)
        np.testing.assert_array_equal(batched[i], own_step(own, qpos[i]))


def test_batches_of_one_layout_share_one_compiled_program():
    """Batches of other robots (another perturbation size, angles only) have one pytree
    structure: the static fields mjx never reads for these models are zeroed, so jit traces
    and compiles once for all of them."""
    from brachx.robot import mjcf

    base = default_robot()
    always = batch.perturbed_fields(base)
    batches = []
    for scale, seed, angles_only in ((1.0, 0, False), (1.5, 3, False), (2.0, 0, True)):
        cfgs, _, _ = perturb.sample_robots(2, scale, seed, base, angles_only=angles_only)
        models = [mjcf.build_full_model(c) for c in cfgs]
        mx, axes = batch.batched_mjx_model(models, always)
        assert batch.check_batched_model(mx, axes, models, [0, 1]) == 0.0
        assert not np.any(mx.geom_aabb) and not np.any(mx.key_qpos)
        batches.append((mx, axes))
    structure = lambda t: jax.tree.structure(t, is_leaf=lambda x: x is None)  # noqa: E731
    assert len({structure(mx) for mx, _ in batches}) == 1
    assert len({structure(ax) for _, ax in batches}) == 1
    traces = []

    @jax.jit
    def mass(mx):
        traces.append(1)
        return jnp.sum(mx.body_mass)

    for mx, _ in batches:
        mass(mx)
    assert len(traces) == 1
