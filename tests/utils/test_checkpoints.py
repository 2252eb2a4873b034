"""``committed``: a fresh state and the same state restored by Orbax run one compiled program."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import orbax.checkpoint as ocp

from brachx.utils.checkpoints import committed


def _init(key):
    # a weakly typed counter beside float weights, as a training state has
    return {"w": jax.random.normal(key, (3,)), "epoch": jnp.asarray(0)}


def _restored(state, where):
    mgr = ocp.CheckpointManager(where)
    mgr.save(1, args=ocp.args.Composite(state=ocp.args.StandardSave(state)))
    mgr.wait_until_finished()
    abstract = jax.eval_shape(_init, jax.random.key(0))
    return mgr.restore(1, args=ocp.args.Composite(state=ocp.args.StandardRestore(abstract)))[
        "state"
    ]


def test_a_restored_state_reuses_the_program_of_a_fresh_one(tmp_path):
    step = jax.jit(lambda s: {"w": s["w"] * 2.0, "epoch": s["epoch"] + 1})
    fresh = jax.jit(_init)(jax.random.key(0))
    back = _restored(fresh, tmp_path / "a")

    # as they come, the two are lowered and compiled apart
    step(fresh), step(back)
    assert step._cache_size() == 2

    step2 = jax.jit(lambda s: {"w": s["w"] * 2.0, "epoch": s["epoch"] + 1})
    a, b = committed(fresh), committed(back)
    out = step2(a)
    step2(out), step2(b)
    assert step2._cache_size() == 1
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(fresh), strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
        assert x.dtype == y.dtype
    assert not a["epoch"].weak_type and a["w"].committed


def test_keys_and_non_arrays_pass_through():
    key = jax.random.key(3)
    tree = committed({"key": key, "n": 4, "x": np.ones(2, np.float32)})
    assert tree["n"] == 4 and isinstance(tree["x"], np.ndarray)
    assert jax.dtypes.issubdtype(tree["key"].dtype, jax.dtypes.prng_key)
    np.testing.assert_array_equal(jax.random.key_data(tree["key"]), jax.random.key_data(key))
