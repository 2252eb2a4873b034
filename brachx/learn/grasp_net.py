"""Learned grasp controller: an MLP regressor from one hand's joint state to its torques.

Paper Sec. 3.2 item 3: once the grasp is triggered, a multilayer perceptron
with two hidden layers of 64 ReLU units maps the hand's 32-D joint state to its
16 joint torques.  Here::

    x   = ([q, dq] - mean) / std                      (32,)  q [rad], dq [rad/s]
    tau = clip(L * MLP(x), -L, L)                     (16,)  [N m], L = torque limit

with ``mean``/``std`` the statistics of the training inputs, and the MLP trained
with Optax Adam to regress the scripted teacher's torques
(:func:`brachx.control.grasp.close_torques`) on the states of its *successful* grasp
scenarios (:mod:`brachx.datasets.grasp_data`).  Joint order (16,) is
:func:`brachx.robot.hand.finger_joint_names`: ff j0-j3, mf, rf, th; both hands share it,
so the network applies to either hand (it is trained and evaluated on hand A).

Training is one pure function (``make_train(settings, limit) -> train(rng,
data)``): epochs and minibatches are nested ``lax.scan`` s inside one ``jit``.

A checkpoint is a directory::

    meta.json   network shape, torque limit, joint order, training summary (JSON)
    state/      Orbax checkpoint of {"params", "mean", "std"}

``meta.json`` is written last, atomically (tmp + rename), after Orbax has
finished its own atomic save, so a checkpoint without it is incomplete and is
refused.  :func:`load_grasp_net` rebuilds the network from the directory alone.

Remake the shipped checkpoint ``checkpoints/grasp_net/`` with
``python train.py --config=configs/grasp.py --workdir=out/grasp
--config.checkpoint_dir=checkpoints/grasp_net`` (:mod:`brachx.jobs.grasp`).
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, NamedTuple

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import struct

from brachx.control import grasp
from brachx.robot import hand
from brachx.utils.checkpoints import META, require_state, restore_state, save_export
from brachx.utils.checkpoints import read_meta as read_export_meta
from brachx.utils.errors import CheckpointError, InputError
from brachx.utils.paths import CHECKPOINTS_DIR

FORMAT = "brachx.grasp_net"
VERSION = 1
HAND_DOF = hand.HAND_DOF  # 16 finger joints per hand
IN_DIM = 2 * HAND_DOF  # q and dq
KIND = "grasp-net"  # how messages name the checkpoint
# The command that remakes the shipped checkpoint (from the repository root).
REMAKE = (
    "python train.py --config=configs/grasp.py --workdir=out/grasp"
    " --config.checkpoint_dir=checkpoints/grasp_net"
)
# Floor of the input standard deviations [rad | rad/s]: the teacher holds the thumb and the
# middle finger's abduction at their targets, so their spread in the data is ~0.01 rad, and a
# perturbation there would otherwise reach the network as a 10-sigma input.
STD_FLOOR = 0.05


class GraspMLP(nn.Module):
    """Plain MLP: ReLU hidden layers of ``hidden`` units, linear output of ``out_dim``."""

    hidden: Sequence[int] = (64, 64)
    out_dim: int = HAND_DOF

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        """x: (..., 32) normalised joint state -> (..., 16) torques in units of the limit."""
        for width in self.hidden:
            x = nn.relu(nn.Dense(width)(x))
        return nn.Dense(self.out_dim)(x)


def features(q: jax.Array, dq: jax.Array) -> jax.Array:
    """Network input (..., 32) from finger positions q (..., 16) [rad], velocities dq [rad/s]."""
    return jnp.concatenate([q, dq], axis=-1)


@struct.dataclass(eq=False)  # identity hash: ``jax.jit(net)`` needs a hashable callable
class GraspNet:
    """The trained regressor; ``net(q (16,), dq (16,)) -> tau (16,)`` [N m], clipped.

    A pytree (params and statistics are leaves, sizes static), so it can be
    passed through ``jit`` and ``vmap`` and called inside them, or be jitted
    itself (``jax.jit(net)``, weights then baked in as constants).
    """

    params: Any  # flax params of GraspMLP
    mean: jax.Array  # (32,) input mean [rad | rad/s]
    std: jax.Array  # (32,) input standard deviation [rad | rad/s]
    hidden: tuple[int, ...] = struct.field(pytree_node=False, default=(64, 64))
    torque_limit: float = struct.field(pytree_node=False, default=1.2)  # [N m]

    def raw(self, q: jax.Array, dq: jax.Array) -> jax.Array:
        """Unclipped torques (..., 16) [N m] for q, dq (..., 16)."""
        # float32 throughout, whatever jax_enable_x64 says, so that a restored
        # checkpoint (stored in float32) reproduces the in-memory network exactly.
        f32 = jnp.float32
        x = (features(q, dq).astype(f32) - self.mean.astype(f32)) / self.std.astype(f32)
        y = GraspMLP(self.hidden).apply({"params": self.params}, x)
        return self.torque_limit * y

    def __call__(self, q: jax.Array, dq: jax.Array) -> jax.Array:
        """Torques (..., 16) [N m] for q (..., 16) [rad], dq (..., 16) [rad/s], clipped."""
        lim = self.torque_limit
        return jnp.clip(self.raw(q, dq), -lim, lim)


def controller(net: GraspNet) -> Callable[[Any, Any], np.ndarray]:
    """Batched NumPy controller ``(q (N, 16), dq (N, 16)) -> tau (N, 16)`` for MuJoCo C loops."""
    f = jax.jit(jax.vmap(net))
    return lambda q, dq: np.asarray(f(jnp.asarray(q, jnp.float32), jnp.asarray(dq, jnp.float32)))


# --- training ---------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class TrainSettings:
    """Static settings of the regressor's training."""

    hidden: tuple[int, ...] = (64, 64)  # hidden layer widths [-]
    learning_rate: float = 1e-3  # Adam step size [-]
    epochs: int = 60  # passes over the training samples [-]
    batch_size: int = 512  # samples per Adam step [-]


class TrainData(NamedTuple):
    """Training and validation samples (float32)."""

    x: jax.Array  # (S, 32) joint states [rad | rad/s]
    y: jax.Array  # (S, 16) teacher torques [N m]
    x_val: jax.Array  # (V, 32)
    y_val: jax.Array  # (V, 16)


def make_train(
    settings: TrainSettings, torque_limit: float
) -> Callable[[jax.Array, TrainData], tuple[GraspNet, dict[str, jax.Array]]]:
    """``train(rng, data) -> (net, metrics)``, pure and jittable.

    Metrics are per epoch (epochs,): ``train/mse`` (mean minibatch loss) and
    ``val/mse`` (whole validation set, unclipped output), both [N^2 m^2].
    """
    module = GraspMLP(tuple(settings.hidden))
    opt = optax.adam(settings.learning_rate)

    def train(rng: jax.Array, data: TrainData) -> tuple[GraspNet, dict[str, jax.Array]]:
        n = data.x.shape[0]
        bs = min(settings.batch_size, n)
        n_batches = n // bs
        mean = data.x.mean(axis=0)
        std = jnp.maximum(data.x.std(axis=0), STD_FLOOR)
        k_init, k_epochs = jax.random.split(rng)
        params = module.init(k_init, jnp.zeros((1, IN_DIM), data.x.dtype))["params"]
        net = GraspNet(params, mean, std, tuple(settings.hidden), float(torque_limit))

        def loss(params: Any, x: jax.Array, y: jax.Array) -> jax.Array:
            pred = net.replace(params=params).raw(x[:, :HAND_DOF], x[:, HAND_DOF:])
            return jnp.mean((pred - y) ** 2)

        def minibatch(carry, idx: jax.Array):
            params, opt_state = carry
            value, grads = jax.value_and_grad(loss)(params, data.x[idx], data.y[idx])
            updates, opt_state = opt.update(grads, opt_state, params)
            return (optax.apply_updates(params, updates), opt_state), value

        def epoch(carry, key: jax.Array):
            perm = jax.random.permutation(key, n)[: n_batches * bs].reshape(n_batches, bs)
            carry, losses = jax.lax.scan(minibatch, carry, perm)
            val = loss(carry[0], data.x_val, data.y_val)
            return carry, {"train/mse": losses.mean(), "val/mse": val}

        keys = jax.random.split(k_epochs, settings.epochs)
        (params, _), metrics = jax.lax.scan(epoch, (params, opt.init(params)), keys)
        return net.replace(params=params), metrics

    return train


def train_data(train: Any, val: Any) -> TrainData:
    """:class:`TrainData` from two :class:`brachx.datasets.grasp_data.Dataset` s."""
    x = lambda d: jnp.asarray(np.concatenate([d.q, d.dq], axis=1), jnp.float32)  # noqa: E731
    y = lambda d: jnp.asarray(d.tau, jnp.float32)  # noqa: E731
    return TrainData(x(train), y(train), x(val), y(val))


# --- checkpoints ------------------------------------------------------------------------


def save_grasp_net(path: str | os.PathLike, net: GraspNet, info: dict | None = None) -> Path:
    """Write ``net`` as a checkpoint directory ``path`` (replacing one there); returns it.

    ``info`` (JSON-serialisable) is stored under ``meta.json["info"]``.
    """
    meta = {
        "format": FORMAT,
        "version": VERSION,
        "hidden": list(net.hidden),
        "in_dim": IN_DIM,
        "out_dim": HAND_DOF,
        "torque_limit": net.torque_limit,
        "joints": [n[2:] for n in hand.finger_joint_names("a_")],
        "inputs": "[q (16) rad, dq (16) rad/s] of one hand, joint order above",
        "outputs": "tau (16) N m, clipped to +-torque_limit",
        "info": info or {},
    }
    state = {"params": net.params, "mean": net.mean, "std": net.std}
    return save_export(path, state, meta)


def read_meta(path: str | os.PathLike) -> dict:
    """``meta.json`` of checkpoint ``path``, checked; raises :class:`CheckpointError`."""
    path = Path(path)
    meta = read_export_meta(path, KIND, FORMAT, VERSION)
    if meta.get("in_dim") != IN_DIM or meta.get("out_dim") != HAND_DOF:
        raise CheckpointError(
            f"incompatible grasp-net checkpoint at {path}: maps {meta.get('in_dim')} ->"
            f" {meta.get('out_dim')}, expected {IN_DIM} -> {HAND_DOF}"
        )
    hidden = meta.get("hidden")
    ok = isinstance(hidden, list) and all(isinstance(h, int) and h > 0 for h in hidden)
    lim = meta.get("torque_limit")
    if not ok or not isinstance(lim, (int, float)) or not lim > 0:
        raise CheckpointError(
            f"incompatible grasp-net checkpoint at {path}: bad hidden={hidden!r} or"
            f" torque_limit={lim!r} in {META}"
        )
    return meta


def load_grasp_net(path: str | os.PathLike) -> GraspNet:
    """The network saved at ``path``: ``net(q (16,), dq (16,)) -> tau (16,)`` [N m].

    Jittable and vmappable.  Raises :class:`CheckpointError` with a one-line
    message if the checkpoint is missing, incomplete or does not match the
    network its metadata describes.
    """
    path = Path(path).resolve()
    meta = read_meta(path)
    hidden = tuple(meta["hidden"])
    params = jax.eval_shape(
        lambda: GraspMLP(hidden).init(jax.random.key(0), jnp.zeros((1, IN_DIM)))["params"]
    )
    vec = jax.ShapeDtypeStruct((IN_DIM,), jnp.float32)
    target = {"params": params, "mean": vec, "std": vec}
    state = restore_state(path, target, KIND, list(hidden))
    lim = float(meta["torque_limit"])
    return GraspNet(state["params"], state["mean"], state["std"], hidden, lim)


# --- the regressor as the brachiation controller's grasp function -------------------------

GRASP_KINDS = ("regressor", "teacher")
SHIPPED = CHECKPOINTS_DIR / "grasp_net"


def grasp_controller(
    kind: str, finger_limit: float, checkpoint: str | os.PathLike | None = None
) -> Callable[[jax.Array, jax.Array], jax.Array]:
    """``grasp_fn(q (16,), dq (16,)) -> tau (16,)`` [N m]: the scripted teacher
    (:func:`brachx.control.grasp.close_torques`) or the regressor of ``checkpoint``
    (default: the shipped one), which must have been trained for ``finger_limit`` [N m];
    otherwise :class:`CheckpointError` (one line)."""
    if kind == "teacher":
        return lambda q, dq: grasp.close_torques(q, dq, finger_limit)
    if kind != "regressor":
        raise InputError(f"grasp = {kind!r}: choose one of {GRASP_KINDS}")
    path = Path(checkpoint or SHIPPED)
    check_checkpoint(path, finger_limit)
    return load_grasp_net(path)


def check_checkpoint(path: str | os.PathLike | None, finger_limit: float) -> dict:
    """The checked ``meta.json`` of the regressor checkpoint ``path`` (default: the shipped
    one), trained for ``finger_limit`` [N m], without restoring any array: a cheap test before
    anything compiles.  Raises :class:`CheckpointError` (one line) otherwise."""
    path = Path(path or SHIPPED)
    meta = read_meta(path)
    require_state(path, KIND)
    if abs(float(meta["torque_limit"]) - finger_limit) > 1e-9:
        raise CheckpointError(
            f"incompatible grasp-net checkpoint at {path}: trained for a finger torque limit of"
            f" {meta['torque_limit']} N m, this robot's is {finger_limit} N m"
        )
    return meta
