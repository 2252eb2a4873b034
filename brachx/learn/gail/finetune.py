"""DAgger on the full model: fine-tune a GAIL policy where it is evaluated (beyond the paper).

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
holding hand, :func:`brachx.control.plans.plan_references`), aggregates the labelled states
over rounds and refits the policy's mean on them (DAgger, Ross et al. 2011).  Every
round draws new robots (``seed + round``, never the evaluation's ``seed``) at each of
``scales``.  Round r's rollouts use the policy of round r - 1, so their success rate
(printed and logged) is that policy's on robots it has not been fitted on.

On courses (``courses`` of :func:`collect`, the policy conditioned on the next bar) every
episode runs its own course of bars, each swing planned for its own gap
(:func:`brachx.control.plans.course_references`), and the labels are PD's on the plan of the
swing under way (:func:`brachx.control.plans.course_pd_policy`), through every swing, hold and
handover of the course.

The job is :mod:`brachx.jobs.gail_finetune` (``configs/gail_finetune.py``).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from brachx.control import brachiation as br
from brachx.control import pd, plans
from brachx.envs import brachiation as E
from brachx.envs.episodes import EpisodeSetup
from brachx.learn.gail.controller import (
    contexts,
    elbow_torque,
    policy_input,
    regrasp_hold,
)
from brachx.learn.gail.networks import GailPolicy, unit_scale
from brachx.robot.batch import take
from brachx.utils import ahead


class Labelled(NamedTuple):
    """Full-model states where the policy drives the elbow, with the PD torque there."""

    x: np.ndarray  # (N, D) the network's inputs
    y: np.ndarray  # (N,) PD's elbow torque [N m] in the holding frame


class Recorder(NamedTuple):
    """The compiled recorder of :func:`collect` and the batch layout it was compiled for."""

    run: object  # jit(vmap(episode))(mx, q0, net, context, refs, gains) -> (stats, x, y, live)
    treedef: object  # tree structure of the batched model
    axes: object  # its vmap in_axes


def _recorder(
    setup: EpisodeSetup, env: E.BrachiationEnv, axes, n_steps: int, handover: float, course: bool
):
    """``jit(vmap(episode))``: one episode per robot with the GAIL network ``net`` (traced,
    shared) driving the elbow, recording its inputs ``x`` (T, D), PD's torque ``y`` (T,)
    and ``live`` (T,), the steps it drives (``course``: PD on each swing's own plan, with
    gains ``g`` episode by episode, :data:`brachx.control.plans.PER_EPISODE_GAINS`, as the
    course job rolls out)."""
    pd_law = plans.course_pd_policy(setup.gains) if course else plans.pd_policy(setup.gains)
    g_axes = plans.PER_EPISODE_GAINS if course else None

    def episode(mx, q0, net, context, refs, g):
        params = E.EnvParams(mx, q0)
        s0 = env.reset(jax.random.key(0), params, g)

        def one(s, _):
            obs = env.observe(s)
            h, k = s.ctrl.holding, s.ctrl.swing
            x = policy_input(net, obs, h, context, k)
            tau = elbow_torque(net, context, obs, h, g.kd, handover, k)
            if net.reads_bars:  # re-grasps as the job's evaluation does
                tau = regrasp_hold(g, context, obs, s.ctrl, tau)
            live = ~s.done & (obs[0] <= handover) & (s.ctrl.phase != br.RELEASE)
            return env.step(params, g, s, tau), (x, pd_law(refs, obs, s.ctrl), live)

        s, rec = jax.lax.scan(one, s0, None, length=n_steps)
        return (E.finalize(s).stats, *rec)

    return jax.jit(jax.vmap(episode, in_axes=(axes, 0, None, 0, 0, g_axes)))


def collect(
    setup: EpisodeSetup,
    net: GailPolicy,
    n: int,
    scale: float,
    seed: int,
    handover: float,
    plan_model: str,
    chunk: int,
    record: Recorder | None = None,
    courses: np.ndarray | None = None,
    fold_tilt: float | None = None,
    fold_release: float = 0.0,
    horizons: tuple[float, ...] = plans.COURSE_HORIZONS,
    departure: tuple[float, float, float] | None = None,
    progress: plans.StageProgress | None = None,
) -> tuple[Labelled, float, Recorder]:
    """Roll ``net`` out on ``n`` robots drawn at ``scale`` with ``seed``, one swing each, or
    each along its course of ``courses`` (n, H + 2, 2); (Labelled, success rate of the
    swings, the compiled recorder, to pass back on the next call).  On courses the swings
    that fold get the release tilt ``fold_tilt`` [rad] (None: the gains' release tilt) and
    open the old hand ``fold_release`` [s] before they start, each swing is planned with
    ``horizons`` [s] and ``departure`` (:func:`brachx.control.plans.course_references`) and
    ends at its plan's horizon, as in the course job.  ``progress`` counts the plans of each
    planning stage (:class:`brachx.utils.progress.Stages`)."""
    if courses is None:
        cell, h = setup.cell(n, scale, seed), 1
    else:
        cell, h = setup.course_cell(courses, scale, seed), int(courses.shape[1]) - 2
    first = record is None
    if first:
        budget = setup.gains if courses is None else plans.course_gains(setup.gains, max(horizons))
        n_steps = E.steps_for(h, budget, cell.env.spec, cell.env.dt)
        run = _recorder(setup, cell.env, cell.axes, n_steps, handover, courses is not None)
        record = Recorder(run, jax.tree.structure(cell.mx), cell.axes)
    # The batch's static (numpy) model fields come from its first robot, so every batch has
    # its own tree structure; the recorder's keeps one compiled program for all rounds (the
    # batched fields, which carry the perturbations, are this batch's).
    mx = jax.tree.unflatten(record.treedef, jax.tree.leaves(cell.mx))
    ctx = contexts(cell.cfgs, courses)
    chunk = max(1, min(chunk, n))
    rolled = unit_scale(net)  # one recorder program for policies of any torque scale

    g = setup.gains
    if courses is not None:
        tilt = float(g.release_tilt)
        fold = plans.course_fold_settings(
            cell.cfgs, cell.q0, courses, tilt, tilt if fold_tilt is None else fold_tilt,
            fold_release,
        )  # fmt: skip

    def gains_of(refs: pd.Reference) -> br.Gains:
        if courses is None:
            return g
        return plans.course_gains(g, plans.course_swing_times(refs), **fold)

    def args(idx: np.ndarray, refs: pd.Reference, gains: br.Gains) -> tuple:
        pick = lambda tree: jax.tree.map(lambda v: v[idx], tree)  # noqa: E731
        q0 = jnp.asarray(cell.q0[idx], jnp.float32)
        per = take(gains, plans.PER_EPISODE_GAINS, idx) if courses is not None else gains
        return (take(mx, record.axes, idx), q0, rolled, jnp.asarray(ctx[idx]), pick(refs), per)

    if first:  # the recorder compiles in the background while the plans solve; nominal
        # plans stand in for them, of the same types (later calls reuse the executable)
        stand_in = plans.nominal_references(pd.load_reference(), n, 2 if courses is None else h)
        ahead.executable(
            record.run, args(np.arange(chunk) % n, stand_in, gains_of(stand_in)), background=True
        )
    if courses is None:
        refs, conv, _ = plans.plan_references(cell.cfgs, cell.q0, hand_b=plan_model)
    else:
        refs, conv, _ = plans.course_references(
            cell.cfgs, cell.q0, courses, h, horizons, hand_b=plan_model, departure=departure,
            progress=progress,
        )  # fmt: skip
    gains = gains_of(refs)
    xs, ys, oks = [], [], []
    for start in range(0, n, chunk):
        idx = np.arange(start, start + chunk) % n
        keep = min(chunk, n - start)
        stats, x, y, live = ahead.call(record.run, *args(idx, refs, gains))
        ok = np.asarray(conv.all(axis=1)[idx][:keep])  # robots without a plan give no labels
        live = np.asarray(live)[:keep] & ok[:, None]
        xs.append(np.asarray(x)[:keep][live])
        ys.append(np.asarray(y)[:keep][live])
        oks.append(np.asarray(stats.success)[:keep, :h].reshape(-1))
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
