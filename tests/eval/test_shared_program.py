"""Controllers that share one compiled rollout: the switched policy runs the chosen branch
only, under vmap, and the Runner routes PD, PD nominal and its GAIL policy through one."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from brachx.control import brachiation as br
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


def test_runner_shares_one_program_between_pd_and_gail_networks_of_one_structure():
    pre, plain = CHECKPOINTS_DIR / "gail_pre_finetune", CHECKPOINTS_DIR / "gail_plain"
    r = Runner(_config(f"pd,pd_nominal,gail,gail@{pre},gail@{plain}"))
    cell = r.setup.cell(3, 1.0, 7)
    refs = plans.nominal_references(r.nominal_ref, 3)
    ctx = np.zeros((3, 6))  # the episodes' contexts: robot (4), the row's bar (2)
    pol_pd, pp_pd, ax_pd = r._one_program("pd", r._pd, refs, cell)
    pol_g, pp_g, ax_g = r._one_program("gail", None, ctx, cell)
    pol_pre, pp_pre, _ = r._one_program(f"gail@{pre}", None, ctx, cell)
    pol_plain, pp_plain, _ = r._one_program(f"gail@{plain}", None, ctx, cell)
    # the shipped policy and the GAIL job's have one architecture (9-D input): one program
    assert pol_pd is pol_g is pol_pre and ax_pd == ax_g == (None, (0, (None, 0)))
    assert [int(p[0]) for p in (pp_pd, pp_g, pp_pre)] == [0, 1, 1]
    # each GAIL cell passes its own network; PD's placeholder is the first listed one
    leaf = lambda pp: jax.tree.leaves(pp[1][1][0])[0]  # noqa: E731
    assert not np.array_equal(leaf(pp_g), leaf(pp_pre))
    np.testing.assert_array_equal(leaf(pp_pd), leaf(pp_g))
    # the placeholders have the shapes of the branch they stand in for
    shapes = lambda t: (jax.tree.structure(t), [np.shape(a) for a in jax.tree.leaves(t)])  # noqa: E731
    assert shapes(pp_pd[1]) == shapes(pp_g[1])
    # the paper's 5-D policy has another structure, so a program of its own
    assert pol_plain is not pol_g and len(r._programs) == 2
    # one episode through the switched program gives that network's own torque
    obs = jnp.asarray([0.1, -0.7, -1.4, 0.5, 1.0])
    ctrl = br.initial_state(2)
    first = jax.tree.map(lambda a: a[0], pp_pre[1][0])
    got = pol_pre((pp_pre[0], (first, (pp_pre[1][1][0], ctx[0]))), obs, ctrl)
    np.testing.assert_allclose(got, r.gail(f"gail@{pre}")(ctx[0], obs, ctrl), rtol=1e-6)
    # a PD-only job compiles the same switched program, gail_checkpoint's network standing
    # in for the branch it never takes; without a readable policy there, PD alone
    alone = Runner(_config("pd"))
    pol_a, pp_a, ax_a = alone._one_program("pd", alone._pd, refs, cell)
    assert pol_a is not alone._pd and ax_a == ax_pd and int(pp_a[0]) == 0
    assert shapes(pp_a[1]) == shapes(pp_pd[1])
    np.testing.assert_array_equal(leaf(pp_a), leaf(pp_g))
    c = _config("pd")
    c.gail_checkpoint = str(CHECKPOINTS_DIR / "grasp_net")  # not a policy
    bare = Runner(c)
    assert bare._one_program("pd", bare._pd, refs, cell)[0] is bare._pd


def test_a_prepared_cell_is_handed_over_once():
    """The robots :meth:`Runner.prepare` builds for a cell are the ones the cell then runs,
    and the runner keeps none after it: a job holds no more cells than it runs at a time."""
    c = _config("pd,gail")
    c.episodes = 3
    r = Runner(c)
    kept = r._cell(1.0, False, keep=True)
    assert len(r._cells) == 1
    assert r._cell(1.0, False) is kept and not r._cells
    assert r._cell(1.0, False) is not kept  # not prepared: built anew
