"""DAgger on the full model: fine-tune a GAIL policy where it is evaluated (beyond the paper).

``python train.py --config=configs/gail_finetune.py --workdir=DIR``.

The GAIL policy is trained in the fast swing model, where the holding hand is a hinge
on its bar.  In the full model the hand holds by friction, and the part of a swing
that loads the grip most is the bottom of the *next* swing, when the straightened arm
passes under the bar: measured on 256 in-distribution episodes of Table 1, GAIL
catching and PD swinging on gave 95.3 % (PD alone 94.5 %), PD catching and GAIL
swinging on 89.5 %.  The swing model has no grip to lose, so no swing-model loss sees it.

This job rolls the policy out in the full MJX model (one swing, its hold and the hold
check, which runs through the first second of the next swing, so both holding hands are
visited), labels every state in which the policy drives the elbow with the torque of
the ``pd`` controller of Table 1 (paper Eq. 7 on a plan re-optimised for that robot and
holding hand, :func:`brachx.planning.plan_references`), aggregates the labelled states
over rounds and refits the policy's mean on them (DAgger, Ross et al. 2011).  Every
round draws new robots (``seed + round``, never the evaluation's ``seed``) at each of
``scales``.  Round r's rollouts use the policy of round r - 1, so their success rate
(printed and logged) is that policy's on robots it has not been fitted on.

Outputs in the workdir: ``policy/`` (the fine-tuned policy, the GAIL checkpoint format,
loadable by ``gail.load_policy`` and ``gail@DIR`` in ``eval.py``), ``rounds.csv``,
``metrics.json`` and, with ``save_labels``, ``labels.npz`` (the aggregate: inputs ``x``
(N, D), PD's torques ``y`` (N,) [N m]).
"""

from __future__ import annotations

import csv
import time
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from brachx import brachiation as br
from brachx import env as E
from brachx import eval_grid, planning
from brachx import evaluate as ev


class Labelled(NamedTuple):
    """Full-model states where the policy drives the elbow, with the PD torque there."""

    x: np.ndarray  # (N, D) the network's inputs
    y: np.ndarray  # (N,) PD's elbow torque [N m] in the holding frame


def validate(config) -> dict[str, Any]:
    """Checked settings (one-line ValueErrors naming the field and value)."""
    settings = eval_grid.validate(config)
    if settings["controllers"] != ["gail"]:
        raise ValueError(f"controllers = {config.controllers!r}: the fine-tune job runs 'gail'")
    if int(config.swings) != 1:
        raise ValueError(f"swings = {config.swings!r}: the fine-tune job rolls out 1 swing")
    for name in ("rounds", "fit_steps", "fit_batch"):
        if int(getattr(config, name)) < 1:
            raise ValueError(f"{name} = {getattr(config, name)!r} must be >= 1")
    if not float(config.fit_lr) > 0:
        raise ValueError(f"fit_lr = {config.fit_lr!r} must be > 0")
    if int(config.seed) == 0:
        raise ValueError("seed = 0 draws the evaluation's robots (eval.py, seed 0); use another")
    return settings


def _recorder(runner: eval_grid.Runner, env: E.BrachiationEnv, axes, n_steps: int):
    """``jit(vmap(episode))(mx, q0, net, pp, refs) -> (stats, x, y, live)``: one episode per
    robot with the GAIL network ``net`` (traced, shared) driving the elbow, recording its
    inputs ``x`` (T, D), PD's torque ``y`` (T,) and ``live`` (T,), the steps it drives."""
    c, g = runner.config, runner.gains
    handover, after = float(c.gail_handover), str(c.gail_after)
    pd = planning.pd_policy(g)

    def episode(mx, q0, net, pp, refs):
        params = E.EnvParams(mx, q0)
        s0 = env.reset(jax.random.key(0), params, g)

        def one(s, _):
            obs = env.observe(s)
            h = s.ctrl.holding
            x = eval_grid.gail_input(net, obs, h, pp["context"], handover, after)
            tau = eval_grid.gail_torque(net, pp, obs, h, g.kd, handover, after, g.kp)
            live = ~s.done & (obs[0] <= handover) & (s.ctrl.phase != br.RELEASE)
            return env.step(params, g, s, tau), (x, pd(refs, obs, h), live)

        s, rec = jax.lax.scan(one, s0, None, length=n_steps)
        return (E.finalize(s).stats, *rec)

    return jax.jit(jax.vmap(episode, in_axes=(axes, 0, None, 0, 0)))


def collect(runner: eval_grid.Runner, net, n: int, scale: float, seed: int, record=None):
    """Roll ``net`` out on ``n`` robots drawn at ``scale`` with ``seed``; (Labelled, success
    rate of the first swing, record), where ``record`` is the compiled recorder (reused)."""
    c = runner.config
    cfgs, q0, _ = ev.sample_robots(n, scale, seed, runner.base, ev.Ranges(perturb_robot=True))
    mx, axes, m0 = ev.robot_batch(cfgs, runner.always, q0)
    env = runner.env(m0)
    refs, conv, _ = planning.plan_references(cfgs, q0, hand_b=c.plan_model)
    if record is None:
        n_steps = E.steps_for(1, runner.gains, env.spec, env.dt)
        record = (_recorder(runner, env, axes, n_steps), jax.tree.structure(mx), axes)
    # The batch's static (numpy) model fields come from its first robot, so every batch has
    # its own tree structure; the recorder's keeps one compiled program for all rounds (the
    # batched fields, which carry the perturbations, are this batch's).
    mx = jax.tree.unflatten(record[1], jax.tree.leaves(mx))
    pp = eval_grid.gail_params(cfgs)
    xs, ys, oks = [], [], []
    chunk = max(1, min(int(c.chunk), n))
    for start in range(0, n, chunk):
        idx = np.arange(start, start + chunk) % n
        keep = min(chunk, n - start)
        pick = lambda tree, idx=idx: jax.tree.map(lambda v: v[idx], tree)  # noqa: E731
        stats, x, y, live = record[0](
            ev._take(mx, record[2], idx),
            jnp.asarray(q0[idx], jnp.float32),
            net,
            pick(pp),
            pick(refs),
        )
        ok = np.asarray(conv.all(axis=1)[idx][:keep])  # robots without a plan give no labels
        live = np.asarray(live)[:keep] & ok[:, None]
        xs.append(np.asarray(x)[:keep][live])
        ys.append(np.asarray(y)[:keep][live])
        oks.append(np.asarray(stats.success)[:keep, 0])
    x, y = np.concatenate(xs).astype(np.float32), np.concatenate(ys).astype(np.float32)
    finite = np.isfinite(x).all(axis=1) & np.isfinite(y)  # a diverging episode labels nothing
    if not finite.all():
        print(f"gail_finetune: dropped {int((~finite).sum())} non-finite labelled states")
    return Labelled(x[finite], y[finite]), float(np.concatenate(oks).mean()), record


def fit(net, data: Labelled, steps: int, batch: int, lr: float, key: jax.Array):
    """``net`` with its mean regressed on ``data`` (``steps`` Adam steps); (net, final loss)."""
    x, y = jnp.asarray(data.x), jnp.asarray(data.y)
    opt = optax.adam(lr)

    def loss_fn(params, xb, yb):
        pred = net.replace(params=params).mean(xb)[..., 0]
        return jnp.mean((pred - yb) ** 2)

    @jax.jit
    def run(params, key):
        def step(carry, k):
            p, st = carry
            i = jax.random.randint(k, (batch,), 0, x.shape[0])
            v, gr = jax.value_and_grad(loss_fn)(p, x[i], y[i])
            up, st = opt.update(gr, st, p)
            return (optax.apply_updates(p, up), st), v

        (p, _), losses = jax.lax.scan(
            step, (params, opt.init(params)), jax.random.split(key, steps)
        )
        return p, losses

    params, losses = run(net.params, key)
    return net.replace(params=params), float(jnp.mean(losses[-max(1, steps // 10) :]))


def run(config, workdir: str | Path) -> dict[str, Any]:
    """The job: ``rounds`` of roll out, label, aggregate, refit; then export the policy."""
    from brachx import cli, gail
    from brachx.render import atomic_path

    validate(config)
    workdir = Path(workdir)
    workdir.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    runner = eval_grid.Runner(config)
    net = gail.load_policy(config.gail_checkpoint)
    scales = eval_grid._floats(config.scales, "scales")
    n = int(config.episodes)
    rows: list[dict[str, Any]] = []
    agg: list[Labelled] = []
    record = None
    key = jax.random.key(int(config.seed))
    print(
        f"gail_finetune: {config.rounds} rounds x {n} episodes at scales {scales};"
        f" policy {config.gail_checkpoint}"
    )
    for r in range(int(config.rounds)):
        t0 = time.perf_counter()
        succ = {}
        for j, scale in enumerate(scales):
            seed = int(config.seed) + 1000 * r + j
            data, rate, record = collect(runner, net, n, scale, seed, record)
            agg.append(data)
            succ[f"success_{scale:g}x"] = rate
        t_roll = time.perf_counter() - t0
        all_data = Labelled(*(np.concatenate(a) for a in zip(*agg, strict=True)))
        key, k_fit = jax.random.split(key)
        net, loss = fit(
            net, all_data, int(config.fit_steps), int(config.fit_batch), float(config.fit_lr), k_fit
        )
        row = {
            "round": r,
            **succ,
            "samples": int(all_data.x.shape[0]),
            "fit_mse": loss,
            "rollout_s": t_roll,
            "round_s": time.perf_counter() - t0,
        }
        rows.append(row)
        print(
            "  "
            + ", ".join(
                f"{k} {v:.4g}" if isinstance(v, float) else f"{k} {v}" for k, v in row.items()
            ),
            flush=True,
        )
    info = {
        "finetuned_from": str(config.gail_checkpoint),
        "rounds": rows,
        "config": cli.config_dict(config),
    }
    out = gail.save_policy(workdir / "policy", net, info)
    if config.save_labels:
        with atomic_path(workdir / "labels.npz") as tmp:
            np.savez(tmp, x=all_data.x, y=all_data.y)
    with atomic_path(workdir / "rounds.csv") as tmp, open(tmp, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    metrics = {
        f"round{row['round']}/{k}": v for row in rows for k, v in row.items() if k != "round"
    }
    metrics["policy"] = str(out)
    metrics["seconds"] = time.perf_counter() - t_start
    print(f"gail_finetune: wrote {out} in {metrics['seconds']:.0f} s")
    return metrics
