"""Learned grasp controller: an MLP regressor from one hand's joint state to its torques.

Paper Sec. 3.2 item 3: once the grasp is triggered, a multilayer perceptron
with two hidden layers of 64 ReLU units maps the hand's 32-D joint state to its
16 joint torques.  Here::

    x   = ([q, dq] - mean) / std                      (32,)  q [rad], dq [rad/s]
    tau = clip(L * MLP(x), -L, L)                     (16,)  [N m], L = torque limit

with ``mean``/``std`` the statistics of the training inputs, and the MLP trained
with Optax Adam to regress the scripted teacher's torques
(:func:`brachx.grasp.close_torques`) on the states of its *successful* grasp
scenarios (:mod:`brachx.grasp_data`).  Joint order (16,) is
:func:`brachx.hand.finger_joint_names`: ff j0-j3, mf, rf, th; both hands share it,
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
``python -m brachx.grasp_net --workdir out/grasp --config.checkpoint_dir=checkpoints/grasp_net``.
"""

from __future__ import annotations

import dataclasses
import json
import os
import sys
import time
from collections.abc import Callable, Sequence
from importlib import metadata
from pathlib import Path
from typing import Any, NamedTuple

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import struct

from brachx import hand
from brachx.config import default_robot

FORMAT = "brachx.grasp_net"
VERSION = 1
HAND_DOF = hand.HAND_DOF  # 16 finger joints per hand
IN_DIM = 2 * HAND_DOF  # q and dq
META = "meta.json"
STATE = "state"
# The command that remakes the shipped checkpoint (from the repository root).
REMAKE = (
    "python -m brachx.grasp_net --workdir out/grasp --config.checkpoint_dir=checkpoints/grasp_net"
)
# Floor of the input standard deviations [rad | rad/s]: the teacher holds the thumb and the
# middle finger's abduction at their targets, so their spread in the data is ~0.01 rad, and a
# perturbation there would otherwise reach the network as a 10-sigma input.
STD_FLOOR = 0.05


class CheckpointError(RuntimeError):
    """A grasp-net checkpoint is missing, incomplete or incompatible (one-line message)."""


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
    """:class:`TrainData` from two :class:`brachx.grasp_data.Dataset` s."""
    x = lambda d: jnp.asarray(np.concatenate([d.q, d.dq], axis=1), jnp.float32)  # noqa: E731
    y = lambda d: jnp.asarray(d.tau, jnp.float32)  # noqa: E731
    return TrainData(x(train), y(train), x(val), y(val))


# --- checkpoints ------------------------------------------------------------------------


def _write_json_atomic(path: Path, obj: Any) -> None:
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    tmp.write_text(json.dumps(obj, indent=2, sort_keys=True) + "\n")
    os.replace(tmp, path)


def save_grasp_net(path: str | os.PathLike, net: GraspNet, info: dict | None = None) -> Path:
    """Write ``net`` as a checkpoint directory ``path`` (replacing one there); returns it.

    ``info`` (JSON-serialisable) is stored under ``meta.json["info"]``.
    """
    import orbax.checkpoint as ocp

    path = Path(path).resolve()
    path.mkdir(parents=True, exist_ok=True)
    (path / META).unlink(missing_ok=True)  # until the new state is complete, refuse to load
    state = {"params": net.params, "mean": net.mean, "std": net.std}
    with ocp.StandardCheckpointer() as ckptr:
        ckptr.save(path / STATE, state, force=True)
        ckptr.wait_until_finished()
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
    _write_json_atomic(path / META, meta)
    return path


def read_meta(path: str | os.PathLike) -> dict:
    """``meta.json`` of checkpoint ``path``, checked; raises :class:`CheckpointError`."""
    path = Path(path)
    if not path.is_dir():
        raise CheckpointError(f"no grasp-net checkpoint at {path}: directory does not exist")
    if not (path / META).is_file():
        raise CheckpointError(
            f"no grasp-net checkpoint at {path}: {META} missing (incomplete save or wrong path)"
        )
    try:
        meta = json.loads((path / META).read_text())
    except (OSError, ValueError) as err:
        raise CheckpointError(f"unreadable grasp-net checkpoint at {path}: {META}: {err}") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise CheckpointError(f"{path} is not a grasp-net checkpoint (format is not {FORMAT!r})")
    if meta.get("version") != VERSION:
        raise CheckpointError(
            f"incompatible grasp-net checkpoint at {path}: version {meta.get('version')!r},"
            f" this brachx reads version {VERSION}"
        )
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
    import orbax.checkpoint as ocp

    path = Path(path).resolve()
    meta = read_meta(path)
    hidden = tuple(meta["hidden"])
    params = jax.eval_shape(
        lambda: GraspMLP(hidden).init(jax.random.key(0), jnp.zeros((1, IN_DIM)))["params"]
    )
    vec = jax.ShapeDtypeStruct((IN_DIM,), jnp.float32)
    target = {"params": params, "mean": vec, "std": vec}
    if not (path / STATE).is_dir():
        raise CheckpointError(f"incomplete grasp-net checkpoint at {path}: {STATE}/ missing")
    try:
        with ocp.StandardCheckpointer() as ckptr:
            state = ckptr.restore(path / STATE, target)
    except Exception as err:  # Orbax raises many types; all mean "does not fit"
        first = str(err).strip().splitlines()[0] if str(err).strip() else ""
        raise CheckpointError(
            f"incompatible grasp-net checkpoint at {path}: {STATE}/ does not match"
            f" hidden={list(hidden)} ({type(err).__name__}: {first[:200]})"
        ) from None
    lim = float(meta["torque_limit"])
    return GraspNet(state["params"], state["mean"], state["std"], hidden, lim)


# --- the job ----------------------------------------------------------------------------


def _settings(config: Any):
    from brachx import grasp_data

    ranges = grasp_data.ScenarioRanges(
        bar_radius=(float(config.bar_radius_min), float(config.bar_radius_max)),
        offset_x=(float(config.offset_x_min), float(config.offset_x_max)),
        offset_z=(-float(config.offset_z), float(config.offset_z)),
        finger_q_noise=float(config.finger_q_noise),
        finger_dq_noise=float(config.finger_dq_noise),
        arm_q_noise=float(np.radians(config.arm_q_noise_deg)),
        arm_dq_range=float(config.arm_dq_range),
    )
    episode = grasp_data.EpisodeSettings(
        close_time=float(config.close_time),
        hold_time=float(config.hold_time),
        settle_time=float(config.settle_time),
        max_slip=float(config.max_slip),
        record_every=int(config.record_every),
        chunk=int(config.chunk),
    )
    train = TrainSettings(
        hidden=tuple(int(h) for h in config.hidden),
        learning_rate=float(config.learning_rate),
        epochs=int(config.epochs),
        batch_size=int(config.batch_size),
    )
    if config.num_train_scenarios < 1 or config.num_val_scenarios < 1:
        raise ValueError("num_train_scenarios and num_val_scenarios must be >= 1")
    return ranges, episode, train


def _rate(k: int, n: int) -> str:
    from brachx.grasp_data import wilson_interval

    lo, hi = wilson_interval(k, n)
    return f"{k}/{n} = {k / n:.1%} [95% Wilson {lo:.1%}, {hi:.1%}]"


def train_from_config(config: Any, workdir: str | os.PathLike) -> dict[str, Any]:
    """Collect teacher data, train, checkpoint and evaluate the grasp regressor.

    ``config`` is :func:`configs.grasp.get_config` (an ``ml_collections``
    ConfigDict or anything with the same attributes).  Writes the checkpoint
    (``config.checkpoint_dir``, default ``<workdir>/grasp_net``) and
    ``<workdir>/metrics.json`` and ``<workdir>/held_out.npz`` (every held-out
    scenario with the teacher's and the regressor's outcome); returns the
    metrics (flat dict, ``group/name``).
    """
    from brachx import grasp_data as gd

    t_start = time.perf_counter()
    workdir = Path(workdir).resolve()
    workdir.mkdir(parents=True, exist_ok=True)
    ranges, episode, settings = _settings(config)
    robot = default_robot()
    lim = robot.finger_torque_limit
    k_train, k_val, k_net = jax.random.split(jax.random.key(int(config.seed)), 3)
    sc_train = gd.sample_scenarios(k_train, int(config.num_train_scenarios), ranges, robot)
    sc_val = gd.sample_scenarios(k_val, int(config.num_val_scenarios), ranges, robot)
    teacher = gd.teacher(lim)

    t0 = time.perf_counter()
    out_train = gd.run_scenarios(sc_train, teacher, robot, episode, record=True)
    out_val = gd.run_scenarios(sc_val, teacher, robot, episode, record=True)
    t_collect = time.perf_counter() - t0
    d_train, d_val = gd.to_dataset(out_train), gd.to_dataset(out_val)
    n_tr, n_val = len(out_train.success), len(out_val.success)
    print(
        f"teacher data: {int(out_train.success.sum())}/{n_tr} training and"
        f" {int(out_val.success.sum())}/{n_val} held-out scenarios succeeded;"
        f" {len(d_train.q)} + {len(d_val.q)} samples ({t_collect:.0f} s)",
        flush=True,
    )
    if len(d_train.q) == 0 or len(d_val.q) == 0:
        raise ValueError("no successful teacher scenario to train or validate on")

    data = train_data(d_train, d_val)
    t0 = time.perf_counter()
    net, hist = jax.jit(make_train(settings, lim))(k_net, data)
    hist = jax.tree.map(np.asarray, hist)
    t_train = time.perf_counter() - t0
    every = max(1, settings.epochs // 10)
    for e in range(every - 1, settings.epochs, every):
        print(
            f"epoch {e + 1:4d}  train MSE {hist['train/mse'][e]:.3e}"
            f"  val MSE {hist['val/mse'][e]:.3e} N^2 m^2",
            flush=True,
        )
    y_val = np.asarray(data.y_val)
    q_val, dq_val = data.x_val[:, :HAND_DOF], data.x_val[:, HAND_DOF:]
    pred_val = np.asarray(jax.jit(jax.vmap(net))(q_val, dq_val))
    metrics: dict[str, Any] = {
        "data/train_scenarios": n_tr,
        "data/val_scenarios": n_val,
        "data/train_teacher_successes": int(out_train.success.sum()),
        "data/train_samples": len(d_train.q),
        "data/val_samples": len(d_val.q),
        "train/mse": float(hist["train/mse"][-1]),
        "val/mse": float(hist["val/mse"][-1]),
        "val/mse_clipped": float(np.mean((pred_val - y_val) ** 2)),
        "val/mse_over_target_var": float(hist["val/mse"][-1] / y_val.var(axis=0).mean()),
        "val/target_var": float(y_val.var(axis=0).mean()),
        "val/max_abs_err": float(np.abs(pred_val - y_val).max()),
    }

    ckpt = Path(config.checkpoint_dir or workdir / "grasp_net").resolve()
    info = {
        "remake": REMAKE,
        "argv": sys.argv[1:],
        "config": _config_dict(config),
        "robot": dataclasses.asdict(robot),
        "versions": {p: metadata.version(p) for p in ("jax", "flax", "optax", "mujoco")},
        "metrics": metrics,
    }
    save_grasp_net(ckpt, net, info)
    loaded = load_grasp_net(ckpt)  # evaluate what was saved

    t0 = time.perf_counter()
    out_net = gd.run_scenarios(sc_val, controller(loaded), robot, episode)
    t_eval = time.perf_counter() - t0
    for name, out in (("teacher", out_val), ("net", out_net)):
        k = int(out.success.sum())
        lo, hi = gd.wilson_interval(k, n_val)
        metrics |= {
            f"eval/{name}_successes": k,
            f"eval/{name}_success": k / n_val,
            f"eval/{name}_success_lo": lo,
            f"eval/{name}_success_hi": hi,
            f"eval/{name}_slip_median": float(np.median(out.slip)),
            f"eval/{name}_slip_max": float(np.max(out.slip)),
            f"eval/{name}_roll_median": float(np.median(out.roll)),
            f"eval/{name}_travel_under_max_slip": float(np.mean(out.travel < episode.max_slip)),
        } | {f"eval/{name}_fail_{c}": v for c, v in gd.failure_causes(out).items()}
    metrics |= {
        "eval/both_succeed": int((out_val.success & out_net.success).sum()),
        "eval/only_teacher_succeeds": int((out_val.success & ~out_net.success).sum()),
        "eval/only_net_succeeds": int((~out_val.success & out_net.success).sum()),
        "time/collect_s": t_collect,
        "time/train_s": t_train,
        "time/eval_s": t_eval,
        "time/total_s": time.perf_counter() - t_start,
    }
    info["metrics"] = metrics
    save_grasp_net(ckpt, net, info)  # the same weights, now with the evaluation in meta.json
    _write_json_atomic(workdir / "metrics.json", metrics)
    per_scenario = {f"scenario_{k}": np.asarray(v) for k, v in sc_val._asdict().items()}
    for name, out in (("teacher", out_val), ("net", out_net)):
        per_scenario |= {f"{name}_{k}": getattr(out, k) for k in gd.SUMMARY_FIELDS}
    np.savez(workdir / "held_out.npz", **per_scenario)

    print(
        f"validation MSE {metrics['val/mse']:.3e} N^2 m^2"
        f" (clipped {metrics['val/mse_clipped']:.3e}; target variance"
        f" {metrics['val/target_var']:.3e})"
    )
    print(f"held-out grasp success, teacher:   {_rate(metrics['eval/teacher_successes'], n_val)}")
    print(f"held-out grasp success, regressor: {_rate(metrics['eval/net_successes'], n_val)}")
    print(
        f"same scenarios: both succeed {metrics['eval/both_succeed']}, only the teacher"
        f" {metrics['eval/only_teacher_succeeds']}, only the regressor"
        f" {metrics['eval/only_net_succeeds']}"
    )
    print(
        f"median slip teacher {metrics['eval/teacher_slip_median'] * 1e3:.2f} mm,"
        f" regressor {metrics['eval/net_slip_median'] * 1e3:.2f} mm; checkpoint {ckpt}"
    )
    return metrics


def _config_dict(config: Any) -> dict:
    d = config.to_dict() if hasattr(config, "to_dict") else dict(vars(config))
    return json.loads(json.dumps(d, default=list))


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m brachx.grasp_net --workdir DIR [--config FILE] [--config.FIELD=value]``."""
    from absl import app, flags
    from ml_collections import config_flags

    from brachx import model

    default = str(model.REPO_ROOT / "configs" / "grasp.py")
    config_flags.DEFINE_config_file("config", default, "grasp job config file", lock_config=True)
    flags.DEFINE_string("workdir", None, "output directory (config, metrics, checkpoint)")
    flags.mark_flag_as_required("workdir")

    def run(_argv: list[str]) -> int:
        config, workdir = flags.FLAGS.config, Path(flags.FLAGS.workdir)
        if config.job != "grasp":
            print(
                f"brachx.grasp_net: config.job is {config.job!r}, expected 'grasp'", file=sys.stderr
            )
            return 2
        workdir.mkdir(parents=True, exist_ok=True)
        _write_json_atomic(workdir / "config.json", _config_dict(config))
        try:
            train_from_config(config, workdir)
        except (ValueError, CheckpointError) as err:
            print(f"brachx.grasp_net: {err}", file=sys.stderr)
            return 1
        return 0

    try:
        app.run(run, argv=list(argv) if argv is not None else None)
    except SystemExit as e:  # absl exits with the return code
        return int(e.code or 0)
    return 0


if __name__ == "__main__":
    sys.exit(main())
