"""Programs compiled ahead of their first call (brachx.utils.ahead)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from brachx.utils import ahead


def test_an_executable_compiled_ahead_serves_every_call_of_its_argument_types():
    traces = []

    def f(x, pp):
        traces.append(1)  # runs once per trace
        return 2.0 * x + pp[0]

    fn = jax.jit(f)
    x, pp = jnp.arange(3.0), (jnp.float32(1.0),)
    first = ahead.executable(fn, (x, pp), background=True)
    np.testing.assert_array_equal(first.result()(x, pp), [1.0, 3.0, 5.0])
    # other values of the same types: the same executable, no new trace
    assert ahead.executable(fn, (x + 1.0, (jnp.float32(5.0),))) is first
    np.testing.assert_array_equal(ahead.call(fn, x, (jnp.float32(5.0),)), [5.0, 7.0, 9.0])
    assert len(traces) == 1
    # another shape, dtype or weak type: a program of its own
    assert ahead.executable(fn, (jnp.arange(4.0), pp)) is not first
    assert ahead.executable(fn, (x, (jnp.int32(1),))) is not first
    assert ahead.executable(fn, (x, (1.0,))) is not first  # a Python float is weakly typed
    assert len(traces) == 4


def test_a_failed_compilation_is_raised_to_the_caller():
    fn = jax.jit(lambda x: jnp.reshape(x, (7,)))  # 3 elements cannot take shape (7,)
    job = ahead.executable(fn, (jnp.arange(3.0),), background=True)
    try:
        job.result()
    except TypeError as err:
        assert "reshape" in str(err)
    else:
        raise AssertionError("a program that cannot be built was compiled")
