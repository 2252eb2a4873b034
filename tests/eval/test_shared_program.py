"""Controllers that share one compiled rollout: the switched policy runs the chosen branch
only, under vmap, and the Runner routes PD, PD nominal and its GAIL policy through one."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from brachx.control import plans
from brachx.eval import rollouts
from brachx.eval.runner import Runner
from brachx.utils.configs import load_config
from brachx.utils.paths import CHECKPOINTS_DIR, CONFIGS_DIR


def test_switched_policy_runs_the_chosen_branch_per_episode_parameters():
    double = lambda p, obs, ctrl: 2.0 * obs[0] + p  # noqa: E731
    negate = lambda p, obs, ctrl: -obs[0] * p[0]  # noqa: E731
    both = rollouts.switched_policy((double, negate))
    obs = jnp.arange(3.0)[:, None] + 1.0  # (3 episodes, 1)
    p0, p1 = jnp.asarray([10.0, 20.0, 30.0]), jnp.asarray([[1.0], [2.0], [3.0]])
    axes = (None, (0, 0))
    run = jax.jit(jax.vmap(both, in_axes=(axes, 0, None)))
    np.testing.assert_array_equal(run((jnp.int32(0), (p0, p1)), obs, None), [12.0, 24.0, 36.0])
    np.testing.assert_array_equal(run((jnp.int32(1), (p0, p1)), obs, None), [-1.0, -4.0, -9.0])
    # the branch index is not batched, so the program keeps a conditional, not a select
    jaxpr = jax.make_jaxpr(jax.vmap(both, in_axes=(axes, 0, None)))(
        (jnp.int32(0), (p0, p1)), obs, None
    )
    assert any(e.primitive.name == "cond" for e in jaxpr.eqns)


def test_take_params_indexes_batched_subtrees_and_passes_shared_ones():
    pp = (jnp.int32(1), (jnp.arange(5.0), jnp.arange(10.0).reshape(5, 2)))
    got = rollouts._take_params(pp, (None, (0, 0)), np.array([4, 0]))
    assert int(got[0]) == 1
    np.testing.assert_array_equal(got[1][0], [4.0, 0.0])
    np.testing.assert_array_equal(got[1][1], [[8.0, 9.0], [0.0, 1.0]])
    shared = {"w": jnp.ones(3)}
    assert rollouts._take_params(shared, None, np.array([0])) is shared


def _config(controllers: str):
    c = load_config(CONFIGS_DIR / "table1.py")
    c.controllers = controllers
    c.gail_checkpoint = str(CHECKPOINTS_DIR / "gail")
    c.grasp_checkpoint = str(CHECKPOINTS_DIR / "grasp_net")
    return c


def test_runner_shares_one_policy_between_pd_and_its_gail_only_when_gail_is_listed():
    r = Runner(_config("pd,pd_nominal,gail"))
    cell = r.setup.cell(3, 1.0, 7)
    refs = plans.nominal_references(r.nominal_ref, 3)
    pol_pd, pp_pd, ax_pd = r._one_program("pd", r._pd, refs, cell)
    pol_g, pp_g, ax_g = r._one_program("gail", r.gail("gail"), np.zeros((3, 4)), cell)
    assert pol_pd is pol_g and ax_pd == ax_g == (None, (0, 0))
    assert int(pp_pd[0]) == 0 and int(pp_g[0]) == 1
    # the placeholders have the shapes of the branch they stand in for
    shapes = lambda t: jax.tree.map(np.shape, t)  # noqa: E731
    assert shapes(pp_pd[1]) == shapes(pp_g[1])
    other = r._one_program("gail@x", r._pd, refs, cell)
    assert other[0] is r._pd and other[2] == 0
    alone = Runner(_config("pd"))
    assert alone._one_program("pd", alone._pd, refs, cell)[0] is alone._pd
