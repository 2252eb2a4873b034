"""Batches of perturbed robots as one ``mjx.Model``: the arrays that differ carry a leading
axis, everything else is shared, so one ``vmap`` over an ``in_axes`` pytree runs them all.

The K models of a batch differ only in a few arrays (masses, inertias, positions); stacking
only those keeps the batch small and lets one compiled rollout serve any batch with the
same layout (:func:`perturbed_fields`).
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from brachx.robot import mjcf
from brachx.robot.config import RobotConfig
from brachx.robot.perturb import sample_robots

# Static (numpy) mjx.Model fields that differ between perturbed robots but that mjx never
# reads for these models: geom bounding boxes and keyframe qpos (stored only), and the
# implementation's hfield bounds (read only for heightfield collisions; the robots have no
# heightfield).  A batch sets them to zeros: jit keys its cache on a pytree's static data,
# so batches that kept their first robot's values would compile once per cell.
UNUSED_STATIC_FIELDS = ("geom_aabb", "key_qpos")
UNUSED_STATIC_IMPL_FIELDS = ("geom_rbound_hfield",)


def canonical_static(mx: mjx.Model, model: mujoco.MjModel) -> mjx.Model:
    """``mx`` with :data:`UNUSED_STATIC_FIELDS` (and the implementation's
    :data:`UNUSED_STATIC_IMPL_FIELDS`) zeroed, so that every batch of one layout has one
    pytree structure and one compiled program serves them all."""
    zero = {f: np.zeros_like(getattr(mx, f)) for f in UNUSED_STATIC_FIELDS}
    impl = mx._impl
    if model.nhfield == 0 and all(hasattr(impl, f) for f in UNUSED_STATIC_IMPL_FIELDS):
        zeros = {f: np.zeros_like(getattr(impl, f)) for f in UNUSED_STATIC_IMPL_FIELDS}
        impl = impl.replace(**zeros)
    return mx.replace(_impl=impl, **zero)


def batched_mjx_model(
    models: list[mujoco.MjModel], always: tuple[str, ...] = ()
) -> tuple[mjx.Model, mjx.Model]:
    """One mjx.Model whose differing arrays carry a leading K axis, and its vmap in_axes.

    Every array field of ``mjx.Model`` that also exists on ``MjModel`` is
    compared across the K models; the traced fields that differ anywhere are
    stacked (axis 0), all others are shared.  Static fields may differ only if
    listed in :data:`UNUSED_STATIC_FIELDS` (zeroed: :func:`canonical_static`).  Model sizes
    must agree.  Fields
    named in ``always`` (``stat.<name>`` for mjStatistic) are stacked even
    where they agree, so batches of different perturbation sizes share one
    ``in_axes`` (and one compiled rollout).
    """
    mx = canonical_static(mjx.put_model(models[0]), models[0])
    batched: dict[str, jax.Array] = {}
    for f in dataclasses.fields(mx):
        ref = getattr(models[0], f.name, None)
        if not isinstance(ref, np.ndarray):
            continue
        vals = [getattr(m, f.name) for m in models]
        if any(v.shape != ref.shape for v in vals):
            raise ValueError(f"models differ in the shape of {f.name}; cannot batch")
        if f.name not in always and all(np.array_equal(v, ref) for v in vals[1:]):
            continue
        if not isinstance(getattr(mx, f.name), jax.Array):
            # Static (numpy) fields of mjx.Model cannot carry a batch axis.
            if f.name not in UNUSED_STATIC_FIELDS:
                raise ValueError(f"static mjx.Model field {f.name} differs between robots")
            continue
        batched[f.name] = jnp.asarray(np.stack(vals), getattr(mx, f.name).dtype)
    # mjStatistic (mean inertia scales the constraint solver's tolerance) is a
    # nested struct: stack those of its fields that differ, like the arrays above.
    stat_batched = {}
    for f in dataclasses.fields(mx.stat):
        vals = [np.asarray(getattr(m.stat, f.name)) for m in models]
        forced = f"stat.{f.name}" in always
        if forced or not all(np.array_equal(v, vals[0]) for v in vals[1:]):
            stat_batched[f.name] = jnp.asarray(np.stack(vals), getattr(mx.stat, f.name).dtype)
    in_axes = jax.tree.map(lambda _: None, mx).replace(**{k: 0 for k in batched})
    stat_axes = jax.tree.map(lambda _: None, mx.stat).replace(**{k: 0 for k in stat_batched})
    in_axes = in_axes.replace(stat=stat_axes)
    return mx.replace(stat=mx.stat.replace(**stat_batched), **batched), in_axes


def take(mx: mjx.Model, in_axes: mjx.Model, idx) -> mjx.Model:
    """Robot(s) ``idx`` (an index, or an index array, possibly traced) of a
    :func:`batched_mjx_model`; an index array keeps the batch's ``in_axes``."""
    return jax.tree.map(lambda a, ax: a if ax is None else a[idx], mx, in_axes)


def check_batched_model(
    mx: mjx.Model, in_axes: mjx.Model, models: list[mujoco.MjModel], indices: list[int]
) -> float:
    """Largest difference between slices of the batch and ``mjx.put_model`` of each robot.

    Every field is compared except :data:`UNUSED_STATIC_FIELDS`, which cannot
    carry a batch axis and are not read when stepping without contacts.
    """
    worst = 0.0
    for i in indices:
        own = mjx.put_model(models[i])
        mine = take(mx, in_axes, i)
        for f in dataclasses.fields(own):
            if f.name in UNUSED_STATIC_FIELDS:
                continue
            for a, b in zip(
                jax.tree.leaves(getattr(mine, f.name)),
                jax.tree.leaves(getattr(own, f.name)),
                strict=True,
            ):
                a, b = np.asarray(a), np.asarray(b)
                if a.shape != b.shape:
                    return math.inf
                if a.size and np.issubdtype(a.dtype, np.number):
                    worst = max(worst, float(np.max(np.abs(a.astype(float) - b.astype(float)))))
    return worst


def perturbed_fields(base: RobotConfig | None = None) -> tuple[str, ...]:
    """Names of the mjx.Model fields that the robot perturbations change (a probe batch).

    Pass them as ``always`` to :func:`batched_mjx_model` to give every perturbation size
    the same in_axes, so that one compiled rollout serves them all.
    """
    cfgs, _, _ = sample_robots(4, 1.0, 12345, base)
    return varying_fields([mjcf.build_full_model(c) for c in cfgs])


def varying_fields(models: list[mujoco.MjModel]) -> tuple[str, ...]:
    """Names of the traced mjx.Model fields (``stat.<name>`` for mjStatistic) that differ
    between ``models`` (a probe batch: :func:`perturbed_fields`, or robots on courses)."""
    mx, axes = batched_mjx_model(models)
    is0 = lambda v: isinstance(v, int) and v == 0  # noqa: E731
    names = [
        f.name
        for f in dataclasses.fields(axes)
        if is0(getattr(axes, f.name)) and isinstance(getattr(mx, f.name), jax.Array)
    ]
    names += [
        f"stat.{f.name}" for f in dataclasses.fields(axes.stat) if is0(getattr(axes.stat, f.name))
    ]
    return tuple(names)
