"""GAIL policy checkpoints: the exported policy (``meta.json`` + Orbax ``state/``) and the
training checkpoints of a run (an Orbax ``CheckpointManager``), and :func:`load_policy`,
which rebuilds the policy from either with no other arguments.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from brachx.envs.swing import CONTEXT_NAMES, INPUT_NAMES, OBS_DIM
from brachx.learn.gail.networks import MLP, OBS_NAMES, GailPolicy
from brachx.utils.checkpoints import (
    META,
    check_header,
    orbax_reason,
    read_meta,
    require_state,
    restore_state,
    save_export,
)
from brachx.utils.errors import CheckpointError

FORMAT = "brachx.gail_policy"
VERSION = 1
KIND = "GAIL policy"  # how messages name the checkpoint
# The command that remakes the shipped checkpoints/gail_pre_finetune (from the repository root).
REMAKE = (
    "python train.py --config=configs/gail.py --workdir=out/gail"
    " --config.checkpoint_dir=checkpoints/gail_pre_finetune"
)


# --- checkpoints ------------------------------------------------------------------------


def policy_arrays(p: GailPolicy) -> dict[str, Any]:
    return {"params": p.params, "obs_mean": p.obs_mean, "obs_std": p.obs_std, "log_std": p.log_std}


def policy_meta(p: GailPolicy, info: dict | None = None) -> dict:
    """JSON description that rebuilds ``p``'s network (sizes, normalisation, limits)."""
    return {
        "format": FORMAT,
        "version": VERSION,
        "hidden": list(p.hidden),
        "in_dim": p.in_dim,
        "out_dim": 1,
        "inputs": "[t since the swing began (s), q1, q2 (rad), dq1, dq2 (rad/s)], holding hand"
        + (
            ", then link lengths l1, l2 (m) and masses m1, m2 (kg), holding hand first"
            if p.context
            else ""
        )
        + (
            ", then the target bar's offset dx, dz (m) from the holding bar" if p.reads_bars else ""
        ),
        "outputs": "elbow torque (N m): torque_scale * MLP((obs - obs_mean) / obs_std), clipped",
        "obs_names": list(OBS_NAMES) + list(p.context),
        "obs_mean": [float(v) for v in np.asarray(p.obs_mean)],
        "obs_std": [float(v) for v in np.asarray(p.obs_std)],
        "torque_scale": p.torque_scale,
        "torque_limit": p.torque_limit,
        "info": info or {},
    }


def save_policy(path: str | os.PathLike, p: GailPolicy, info: dict | None = None) -> Path:
    """Export ``p`` as ``path/{meta.json, state/}`` (meta.json last, atomically)."""
    return save_export(path, policy_arrays(p), policy_meta(p, info))


def _check_meta(meta: Any, where: Path) -> dict:
    check_header(meta, where, KIND, FORMAT, VERSION)
    names = meta.get("obs_names")
    if not isinstance(names, list) or tuple(names[:OBS_DIM]) != OBS_NAMES:
        raise CheckpointError(f"incompatible {KIND} checkpoint at {where}: inputs {names!r}")
    if tuple(names[OBS_DIM:]) not in ((), CONTEXT_NAMES, INPUT_NAMES):
        raise CheckpointError(
            f"incompatible {KIND} checkpoint at {where}: robot inputs {names[OBS_DIM:]!r},"
            f" this brachx knows {list(INPUT_NAMES)} (or its first {len(CONTEXT_NAMES)})"
        )
    if meta.get("in_dim") != len(names) or meta.get("out_dim") != 1:
        raise CheckpointError(f"incompatible {KIND} checkpoint at {where}: wrong input/output size")
    hidden = meta.get("hidden")
    if not (
        isinstance(hidden, list) and hidden and all(isinstance(h, int) and h > 0 for h in hidden)
    ):
        raise CheckpointError(f"incompatible {KIND} checkpoint at {where}: bad hidden={hidden!r}")
    return meta


def _abstract_policy(hidden: tuple[int, ...], in_dim: int = OBS_DIM) -> dict[str, Any]:
    params = jax.eval_shape(
        lambda: MLP(hidden).init(jax.random.key(0), jnp.zeros((1, in_dim)))["params"]
    )
    v = jax.ShapeDtypeStruct((in_dim,), jnp.float32)
    return {
        "params": params,
        "obs_mean": v,
        "obs_std": v,
        "log_std": jax.ShapeDtypeStruct((1,), jnp.float32),
    }


def _from_arrays(arr: dict, meta: dict) -> GailPolicy:
    return GailPolicy(
        arr["params"],
        arr["obs_mean"],
        arr["obs_std"],
        arr["log_std"],
        tuple(meta["hidden"]),
        float(meta["torque_scale"]),
        float(meta["torque_limit"]),
        tuple(meta["obs_names"][OBS_DIM:]),
    )


def read_policy_meta(path: str | os.PathLike) -> dict:
    """The checked ``meta.json`` of the policy at ``path`` (an exported policy or a training
    checkpoint directory, as :func:`load_policy` takes), without restoring any array: a
    cheap test that ``path`` holds a policy this brachx reads.  Raises
    :class:`CheckpointError` (one line) otherwise."""
    return _open(Path(path).resolve())[0]


def _open(path: Path) -> tuple[dict, Any, int | None]:
    """``(meta, manager, step)`` of the policy at ``path``: an export has no manager (None,
    None); a training directory's latest step has its meta restored."""
    if not path.is_dir():
        raise CheckpointError(f"no {KIND} checkpoint at {path}: directory does not exist")
    if (path / META).is_file():
        meta = _check_meta(read_meta(path, KIND, FORMAT, VERSION), path)
        require_state(path, KIND)
        return meta, None, None
    mgr, step = _latest_step(path)
    return _check_meta(_restore_meta(mgr, step, path), path), mgr, step


def _latest_step(path: Path) -> tuple[Any, int]:
    """The manager of the training checkpoints in directory ``path`` and their latest step;
    a directory without step folders is refused before Orbax looks at it."""
    if not any(p.is_dir() and p.name.isdigit() for p in path.iterdir()):
        raise CheckpointError(f"no {KIND} checkpoint at {path}: no {META} and no training steps")
    mgr = manager(path, create=False)
    step = mgr.latest_step()
    if step is None:
        raise CheckpointError(f"no {KIND} checkpoint at {path}: no {META} and no training steps")
    return mgr, step


def _restore_meta(mgr: Any, step: int, path: Path) -> Any:
    import orbax.checkpoint as ocp

    try:
        return mgr.restore(step, args=ocp.args.Composite(meta=ocp.args.JsonRestore()))["meta"]
    except Exception as err:  # Orbax raises many types; all mean "not a readable step"
        raise CheckpointError(
            f"unreadable {KIND} checkpoint at {path}: step {step} ({orbax_reason(err)})"
        ) from None


def load_policy(path: str | os.PathLike) -> GailPolicy:
    """The policy at ``path``: ``policy(obs (..., D)) -> tau (..., 1)`` [N m], jittable.

    D = ``policy.in_dim``: 5, 9 for a policy with robot inputs, 11 with bar inputs too
    (``policy.context``).

    ``path`` is an exported policy (``meta.json`` + ``state/``) or a training
    checkpoint directory (``<workdir>/checkpoints``; its latest step is used).
    Raises :class:`CheckpointError` with a one-line message otherwise.
    """
    import orbax.checkpoint as ocp

    path = Path(path).resolve()
    meta, mgr, step = _open(path)
    if mgr is None:
        abstract = _abstract_policy(tuple(meta["hidden"]), meta["in_dim"])
        return _from_arrays(restore_state(path, abstract, KIND, meta["hidden"]), meta)
    arr = mgr.restore(
        step,
        args=ocp.args.Composite(
            policy=ocp.args.StandardRestore(_abstract_policy(tuple(meta["hidden"]), meta["in_dim"]))
        ),
    )["policy"]
    return _from_arrays(arr, meta)


def manager(directory: Path, max_to_keep: int = 3, create: bool = True):
    import orbax.checkpoint as ocp

    opts = ocp.CheckpointManagerOptions(max_to_keep=max_to_keep, create=create)
    return ocp.CheckpointManager(directory, options=opts, item_names=("state", "policy", "meta"))
