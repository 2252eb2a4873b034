"""The ``eval`` job: controllers x perturbation grid on the full model, one compiled batch each.

Controllers (``config.controllers``, comma-separated):

* ``pd``          paper Eq. (7) tracking a plan re-optimised for every
                  episode's robot and start (:func:`brachx.planning.plan_references`);
* ``pd_nominal``  the same PD tracking the one nominal plan (what an offline
                  plan gives a robot it was not made for);
* ``gail``        the learned swing policy (``config.gail_checkpoint``);
* ``gail@DIR``    the learned swing policy of the checkpoint ``DIR`` (to put
                  variants, e.g. the plain paper version, in one table).

For every (controller, scale) cell, ``config.episodes`` robots and starts are
drawn (the expert ranges times the scale; with ``angles_only`` only the start
angles), every episode runs ``config.swings`` swings in one jit-compiled,
vmapped MJX rollout (one compile per controller: every scale shares the
same batch layout), and :func:`brachx.evaluate.summarize` gives rates with
95% intervals.  Outputs in the workdir: ``metrics.json`` (schema in
``docs/evaluation.md``), ``table.md`` and ``success.png``.
"""

from __future__ import annotations

import json
import math
import os
import time
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from brachx import brachiation as br
from brachx import env as E
from brachx import evaluate as ev
from brachx import planning

CONTROLLERS = ("pd", "pd_nominal", "gail")


def _floats(text: str, name: str) -> list[float]:
    try:
        vals = [float(v) for v in str(text).split(",") if v.strip()]
    except ValueError:
        raise ValueError(f"{name} = {text!r}: expected comma-separated numbers") from None
    if not vals or any(not math.isfinite(v) or v < 0 for v in vals):
        raise ValueError(f"{name} = {text!r}: expected finite numbers >= 0")
    return vals


def validate(config) -> dict[str, Any]:
    """Checked settings of the job (one-line errors naming the field and value)."""
    ctrls = [c.strip() for c in str(config.controllers).split(",") if c.strip()]
    bad = [c for c in ctrls if c not in CONTROLLERS and not c.startswith("gail@")]
    if not ctrls or bad:
        raise ValueError(
            f"controllers = {config.controllers!r}: choose from {list(CONTROLLERS)} or gail@DIR"
        )
    for c in ctrls:
        if c.startswith("gail@") and not Path(c[5:]).is_dir():
            raise ValueError(f"controllers: {c!r}: no checkpoint directory {c[5:]!r}")
    for name in ("episodes", "swings", "chunk"):
        if int(getattr(config, name)) < 1:
            raise ValueError(f"{name} = {getattr(config, name)!r} must be >= 1")
    from brachx.swing_model import HAND_B_MODES

    if config.plan_model not in HAND_B_MODES:
        raise ValueError(f"plan_model = {config.plan_model!r}: choose one of {HAND_B_MODES}")
    if not -90.0 <= float(config.release_tilt_deg) <= 90.0:
        raise ValueError(f"release_tilt_deg = {config.release_tilt_deg!r} must be in [-90, 90]")
    if config.grasp not in ("regressor", "teacher"):
        raise ValueError(f"grasp = {config.grasp!r}: choose 'regressor' or 'teacher'")
    check_gail_handover(float(config.gail_handover), config.gail_after)
    if "gail" in ctrls and not Path(config.gail_checkpoint).exists():
        raise ValueError(f"gail_checkpoint = {config.gail_checkpoint!r}: no such checkpoint")
    if config.grasp == "regressor" and not Path(config.grasp_checkpoint).exists():
        raise ValueError(f"grasp_checkpoint = {config.grasp_checkpoint!r}: no such checkpoint")
    return {"controllers": ctrls, "scales": _floats(config.scales, "scales")}


def _grasp_fn(config, finger_limit: float):
    if config.grasp == "teacher":
        from brachx import grasp

        return lambda q, dq: grasp.close_torques(q, dq, finger_limit)
    from brachx import grasp_net

    return grasp_net.load_grasp_net(config.grasp_checkpoint)


def swing_inference_seconds(policy, steps: int, repeats: int = 20) -> float:
    """Wall time of the policy alone over one swing of ``steps`` control steps [s]."""
    obs = jnp.zeros((steps, 5), jnp.float32).at[:, 0].set(jnp.arange(steps) * 0.002)
    f = jax.jit(lambda o: jax.lax.map(lambda x: policy(x, jnp.int32(0)), o))
    jax.block_until_ready(f(obs))
    t0 = time.perf_counter()
    for _ in range(repeats):
        jax.block_until_ready(f(obs))
    return (time.perf_counter() - t0) / repeats


# what drives the elbow after the GAIL policy's handover time
GAIL_AFTER = ("damp", "hold", "posture")


def check_gail_handover(handover: float, after: str) -> None:
    """One-line ValueError for a bad ``gail_handover`` [s] or ``gail_after``."""
    if not (math.isfinite(handover) and handover > 0):
        raise ValueError(f"gail_handover = {handover!r} must be a time > 0 [s]")
    if after not in GAIL_AFTER:
        raise ValueError(f"gail_after = {after!r}: choose one of {GAIL_AFTER}")


def gail_input(
    net, obs: jax.Array, holding: jax.Array, context: jax.Array, handover: float, after: str
) -> jax.Array:
    """What the network ``net`` (a :class:`brachx.gail.GailPolicy`) reads in the full model:
    ``obs`` (5,), its time held at ``handover`` when ``after = "hold"``, then the robot's
    ``context`` (4,) in the holding frame for a policy with robot inputs."""
    from brachx import gail_env

    x = obs
    if after == "hold":
        x = x.at[0].set(jnp.minimum(obs[0], handover))
    if net.context:
        x = jnp.concatenate([x, gail_env.holding_context(jnp.asarray(context), holding)])
    return x


def gail_torque(
    net,
    pp: Any,
    obs: jax.Array,
    holding: jax.Array,
    kd: float | jax.Array,
    handover: float,
    after: str,
    kp: float | jax.Array,
) -> jax.Array:
    """Elbow torque [N m] of the GAIL network ``net`` in the full model (see :func:`gail_policy`;
    ``net`` may be traced, e.g. while it is fine-tuned)."""
    tau = jnp.reshape(net(gail_input(net, obs, holding, pp["context"], handover, after)), ())
    if after == "hold":
        return tau
    late = -kd * obs[4]
    if after == "posture":
        late = late + kp * (jnp.asarray(pp["q2_hold"])[holding] - obs[2])
    return jnp.where(obs[0] <= handover, tau, late)


def gail_policy(
    checkpoint: str,
    kd: float | jax.Array = 2.0,
    handover: float = 1.0,
    after: str = "damp",
    kp: float | jax.Array = 40.0,
):
    """The GAIL policy of ``checkpoint`` as ``policy(pp, obs (5,), holding) -> torque``.

    ``pp`` (:func:`gail_params`) holds the episode's robot: ``context`` (4,), its
    :func:`brachx.gail_env.robot_context` for a policy with robot inputs (turned
    to the holding frame here; a policy with the paper's 5-D input ignores it),
    and ``q2_hold`` (2,), the elbow angle of the catch posture per holding hand.
    The policy drives the elbow for the first ``handover`` seconds of a swing
    (it was trained on swings of 1.0 s).  After that, through the hold, the
    release and the hang from the new bar: ``after = "damp"`` only damps the
    elbow (``-kd * dq2``); ``"hold"`` keeps the policy on with its time input
    held at ``handover``; ``"posture"`` holds the catch posture with PD
    (``kp (q2_hold - q2) - kd dq2``), as PD keeps its plan's final posture.
    """
    from brachx import gail

    check_gail_handover(handover, after)
    net = gail.load_policy(checkpoint)

    def policy(pp: Any, obs: jax.Array, holding: jax.Array | None = None) -> jax.Array:
        h = jnp.int32(0) if holding is None else holding
        return gail_torque(net, pp, obs, h, kd, handover, after, kp)

    return policy


def gail_params(cfgs: list) -> dict[str, np.ndarray]:
    """Per-episode parameters of a :func:`gail_policy`: ``context`` (n, 4), the robots'
    :func:`brachx.gail_env.robot_context`, and ``q2_hold`` (n, 2) [rad], the elbow angle of
    the catch posture while hand A (0) and hand B (1) hold (``model.target_posture`` of the
    robot and of its swapped robot, as the PD plans end)."""
    from brachx import gail_env, model

    return {
        "context": np.stack([gail_env.robot_context(c) for c in cfgs]),
        "q2_hold": np.array(
            [
                [model.target_posture(c)[1], model.target_posture(planning.swapped(c))[1]]
                for c in cfgs
            ],
            np.float32,
        ),
    }


def gail_robot_params(cfg) -> dict[str, jax.Array]:
    """:func:`gail_params` of the one robot ``cfg``, without the episode axis."""
    return jax.tree.map(lambda a: jnp.asarray(a[0]), gail_params([cfg]))


def gail_swing(checkpoint: str, kd: float | jax.Array = 2.0, cfg=None):
    """The GAIL policy of ``checkpoint`` for one robot ``cfg`` (default: the nominal robot) as
    ``swing_fn(obs (5,), holding) -> elbow torque`` [N m] (see :func:`gail_policy`)."""
    from brachx.config import default_robot

    pol = gail_policy(checkpoint, kd)
    pp = gail_robot_params(cfg or default_robot())
    return lambda obs, holding=None: pol(pp, obs, holding)


class Runner:
    """Holds the environment and one compiled rollout per controller."""

    def __init__(self, config) -> None:
        from brachx.config import default_robot

        self.config = config
        swings = int(config.swings)
        self.base = default_robot().replace(bar_count=max(int(config.bar_count), swings + 3))
        self.spec = E.EnvSpec(
            max_swings=swings + 1,
            check_time=float(config.check_time),
            fall_distance=float(config.fall_distance),
            max_slip=float(config.max_slip),
            max_slip_roll=float(config.max_slip_roll),
        )
        self.gains = br.default_gains(
            elbow_limit=self.base.elbow_torque_limit,
            finger_limit=self.base.finger_torque_limit,
        )._replace(
            kp=jnp.float32(config.kp),
            kd=jnp.float32(config.kd),
            hold_time=jnp.float32(config.hold_time),
            trigger_radius=jnp.float32(config.trigger_radius),
            release_tilt=jnp.float32(np.radians(float(config.release_tilt_deg))),
        )
        self.always = ev.perturbed_fields(self.base)
        self.grasp_fn = _grasp_fn(config, self.base.finger_torque_limit)
        self.nominal_ref = br.load_reference()
        self._env = None
        self._gail: dict[str, Any] = {}
        self._pd = None

    def env(self, m0) -> E.BrachiationEnv:
        if self._env is None:
            self._env = E.BrachiationEnv(m0, self.spec, self.grasp_fn, cfg=self.base)
        return self._env

    def gail(self, controller: str = "gail"):
        """A GAIL policy as ``policy(pp, obs, holding)`` (see :func:`gail_policy`)."""
        if controller not in self._gail:
            ckpt = controller[5:] if controller.startswith("gail@") else self.config.gail_checkpoint
            self._gail[controller] = gail_policy(
                ckpt,
                self.gains.kd,
                float(self.config.gail_handover),
                str(self.config.gail_after),
                self.gains.kp,
            )
        return self._gail[controller]

    def cell(
        self, controller: str, scale: float, angles_only: bool | None = None, progress=None
    ) -> dict[str, Any]:
        """Evaluate one (controller, scale) cell; the summary plus timings."""
        c = self.config
        angles_only = bool(c.angles_only) if angles_only is None else angles_only
        ranges = ev.Ranges(perturb_robot=not angles_only)
        cfgs, q0, _ = ev.sample_robots(int(c.episodes), scale, int(c.seed), self.base, ranges)
        mx, axes, m0 = ev.robot_batch(cfgs, self.always, q0)
        env = self.env(m0)
        info: dict[str, Any] = {}
        n = len(cfgs)
        if controller in ("pd", "pd_nominal"):
            if controller == "pd":
                refs, conv, tim = planning.plan_references(cfgs, q0, hand_b=c.plan_model)
                info["plans_converged"] = int(conv.all(axis=1).sum())
                info["compute_s_per_trajectory"] = tim["per_trajectory_ms"] / 1e3
            else:
                refs = planning.nominal_references(self.nominal_ref, n)
                conv = np.ones((n, 2), bool)
                info["compute_s_per_trajectory"] = float("nan")  # one offline solve for all
            if self._pd is None:
                self._pd = planning.pd_policy(self.gains)
            policy, pp, pp_axes = self._pd, refs, 0
        else:
            policy = self.gail(controller)
            pp, pp_axes = gail_params(cfgs), 0
            conv = np.ones((n, 2), bool)
        res, timings = ev.run(
            env,
            policy,
            pp,
            pp_axes,
            self.gains,
            mx,
            axes,
            q0,
            int(c.swings),
            int(c.chunk),
            progress,
        )
        # An episode without a converged plan is a failure of its first swing ("no plan").
        no_plan = ~conv.all(axis=1)
        res["success"][no_plan] = False
        summary = ev.summarize(res, int(c.swings))
        summary["no_plan"] = int(no_plan.sum())
        summary.update(info)
        summary["timings"] = timings
        return summary


def _row(ctrl: str, scale: float, s: dict[str, Any]) -> str:
    return (
        f"| {ctrl} | {scale:g} | {ev.fmt_rate(s['swing_success'])} | "
        f"{ev.fmt_rate(s['episode_success'])} | {ev.fmt_mean(s['energy_J'], 1)} | "
        f"{ev.fmt_mean(s['energy_elbow_J'], 1)} | {ev.fmt_mean(s['u2_N2m2s'], 1)} | "
        f"{ev.fmt_mean(s['cycle_time_s'], 3)} | {s['faults']} | "
        + ", ".join(f"{k} {v}" for k, v in s["causes"].items() if v)
        + " |"
    )


TABLE_HEAD = (
    "| controller | scale | swing success [95% CI] | episode success | energy all [J] | "
    "energy elbow [J] | int u^2 [N^2 m^2 s] | cycle [s] | faults | failures |\n"
    "|---|---|---|---|---|---|---|---|---|---|"
)


def _write_atomic(path: Path, text: str) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def _plot(results: dict, path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.5, 3.6))
    for ctrl, cells in results.items():
        xs = sorted(cells, key=float)
        p = np.array([cells[x]["swing_success"] for x in xs], float)
        xv = [float(x) for x in xs]
        ax.errorbar(
            xv,
            100 * p[:, 0],
            yerr=[100 * (p[:, 0] - p[:, 1]), 100 * (p[:, 2] - p[:, 0])],
            marker="o",
            capsize=3,
            label=ctrl,
        )
    ax.set_xlabel("perturbation size (x expert ranges)")
    ax.set_ylabel("swing success [%]")
    ax.set_ylim(-2, 102)
    ax.set_title(title, fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    tmp = path.with_name(path.stem + ".tmp.png")
    fig.savefig(tmp, dpi=120)
    plt.close(fig)
    os.replace(tmp, path)


def run(config, workdir: str | Path) -> dict[str, Any]:
    """The job; prints one table row per cell as it finishes."""
    settings = validate(config)
    workdir = Path(workdir)
    runner = Runner(config)
    kind = "start angles only" if config.angles_only else "robot and start angles"
    print(
        f"eval: {config.episodes} episodes x {config.swings} swings per cell; "
        f"perturbed: {kind}; grasp: {config.grasp}"
    )
    print(TABLE_HEAD)
    results: dict[str, dict[str, Any]] = {}
    for ctrl in settings["controllers"]:
        results[ctrl] = {}
        for scale in settings["scales"]:
            s = runner.cell(ctrl, scale)
            results[ctrl][f"{scale:g}"] = s
            print(_row(ctrl, scale, s), flush=True)
            t = s["timings"]
            print(
                f"  ({t['episodes_per_s']:.2f} episodes/s, {t['steps_per_s']:.0f} env-steps/s, "
                f"first chunk incl. compile {t['first_chunk_s']:.0f} s)",
                flush=True,
            )
    meta = {"config": config.to_dict(), "kind": kind, "paper_table1": ev.PAPER_TABLE1}
    doc = {"meta": meta, "results": results}
    workdir.mkdir(parents=True, exist_ok=True)
    _write_atomic(workdir / "metrics.json", json.dumps(doc, indent=2, default=float))
    rows = [TABLE_HEAD] + [
        _row(ctrl, float(sc), s) for ctrl, cells in results.items() for sc, s in cells.items()
    ]
    _write_atomic(workdir / "table.md", "\n".join(rows) + "\n")
    _plot(results, workdir / "success.png", f"{config.swings}-swing episodes, {kind}")
    print(f"eval: wrote {workdir / 'metrics.json'}, table.md, success.png")
    return doc
