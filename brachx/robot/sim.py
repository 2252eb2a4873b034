"""Stepping MuJoCo (C) and MJX with the same controllers.

A controller is a pure function ``policy(model, data) -> ctrl (nu,)``; a
recorder is ``record(model, data) -> pytree``.  :func:`mjx_rollout` runs one
environment for a static number of steps in a ``lax.scan`` and returns the
final data and the recorded pytree stacked over time; ``jax.vmap`` it for
batches.  :func:`c_rollout` runs the same functions with MuJoCo C for
reference, converting arrays at the boundary only.

:func:`step`, :func:`forward` and :func:`kinematics` are ``mjx.step``, ``mjx.forward`` and
``mjx.kinematics`` under one ``jax.jit`` each, and every traced program of the package steps
through them.  jax caches a jitted function's trace per argument types (and its batching
per vmap layout), so the second program of a process that steps the same model reuses the
first one's jaxpr: tracing a full-model episode falls from about 11 s to about 3 s on this
2-core CPU.  Inside a trace the nested ``jit`` is inlined by XLA: the compiled program and
its speed are those of the plain call.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

Policy = Callable[[Any, Any], jax.Array]
Recorder = Callable[[Any, Any], Any]


def mjx_rollout(
    mx: mjx.Model, d: mjx.Data, n_steps: int, policy: Policy, record: Recorder
) -> tuple[mjx.Data, Any]:
    """``n_steps`` MJX steps of one environment; returns (final data, records (T, ...))."""

    def body(d: mjx.Data, _):
        d = d.replace(ctrl=policy(mx, d))
        d = step(mx, d)
        return d, record(mx, d)

    return jax.lax.scan(body, d, None, length=n_steps)


def c_rollout(
    m: mujoco.MjModel, d: mujoco.MjData, n_steps: int, policy: Policy, record: Recorder
) -> Any:
    """The same loop in MuJoCo C (mutates ``d``); records stacked over time as numpy."""
    out = []
    for _ in range(n_steps):
        d.ctrl[:] = np.asarray(policy(m, d))
        mujoco.mj_step(m, d)
        out.append(record(m, d))
    return jax.tree.map(lambda *xs: np.stack(xs), *out)


step = jax.jit(mjx.step)
forward = jax.jit(mjx.forward)
kinematics = jax.jit(mjx.kinematics)


def make_data(
    mx: mjx.Model, qpos: np.ndarray, qvel: np.ndarray | None = None, kinematics_only: bool = False
) -> mjx.Data:
    """MJX data at (qpos, qvel), with the forward pass computed.

    ``kinematics_only``: only ``mjx.kinematics`` (body and site poses: ``xpos``, ``xquat``,
    ``site_xpos``, ...), not the contacts, constraint forces and accelerations of the full
    forward pass.  That is all a state needs whose next use is ``mjx.step``, which
    recomputes everything else from ``qpos``, ``qvel`` and ``ctrl`` (the solver's warm start
    ``qacc_warmstart`` is zero either way: only the integrator writes it), so the rollout
    that follows is the same to the bit; in a compiled rollout it saves a second full
    forward pass (the collision and constraint code, about a third of a full-model
    program's compile time).

    Inside a trace (jit, vmap, scan) the pass is traced into the caller's program (its trace
    shared, see the module docstring).
    Called on concrete arrays it runs as one compiled program: eager ``mjx.forward`` of the
    full model dispatches thousands of small operations one by one (131 s on this 2-core
    CPU, against 34 s to compile it and 13 s from the compilation cache).
    """
    d = mjx.make_data(mx)
    d = d.replace(qpos=jnp.asarray(qpos, d.qpos.dtype))
    if qvel is not None:
        d = d.replace(qvel=jnp.asarray(qvel, d.qvel.dtype))
    return kinematics(mx, d) if kinematics_only else forward(mx, d)


def is_finite(d: mjx.Data) -> jax.Array:
    """True when qpos and qvel hold no NaN or Inf (a diverged simulation)."""
    return jnp.all(jnp.isfinite(d.qpos)) & jnp.all(jnp.isfinite(d.qvel))
