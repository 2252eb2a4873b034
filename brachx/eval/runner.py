"""Evaluation cells: a controller on a batch of perturbed full-model robots, summarised.

Controllers (by name):

* ``pd``          paper Eq. (7) tracking a plan re-optimised for every episode's robot and
                  start (:func:`brachx.control.plans.plan_references`);
* ``pd_nominal``  the same PD tracking the one nominal plan (what an offline plan gives a
                  robot it was not made for);
* ``gail``        the learned swing policy of the config's ``gail_checkpoint``;
* ``gail@DIR``    the learned swing policy of the checkpoint ``DIR`` (to put variants, e.g.
                  the plain paper version, in one table).

:class:`Runner` holds the job's :class:`brachx.envs.episodes.EpisodeSetup` and one
compiled rollout per controller (PD, PD nominal and the config's GAIL policy share one, by
:func:`brachx.eval.rollouts.switched_policy`, when ``gail`` is among the controllers); every
cell (any perturbation size, angles only or robots too) runs the same compiled program.
"""

from __future__ import annotations

import time
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from brachx.control import brachiation as br
from brachx.control import pd, plans
from brachx.envs.episodes import EpisodeSetup
from brachx.eval import rollouts
from brachx.learn import gail, grasp_net
from brachx.robot.config import RobotConfig
from brachx.utils.configs import config_dict, names

CONTROLLERS = ("pd", "pd_nominal", "gail")
# Fields that choose what a job evaluates, not how a cell runs: a Runner serves any values.
JOB_FIELDS = ("job", "controllers", "scales", "recovery_scales")


def swing_inference_seconds(policy, steps: int, repeats: int = 20) -> float:
    """Wall time of ``policy(obs (5,), ctrl)`` alone over one swing of ``steps`` control
    steps [s] (after compilation, the mean of ``repeats`` runs)."""
    obs = jnp.zeros((steps, 5), jnp.float32).at[:, 0].set(jnp.arange(steps) * 0.002)
    ctrl = br.initial_state(0)
    f = jax.jit(lambda o: jax.lax.map(lambda x: policy(x, ctrl), o))
    jax.block_until_ready(f(obs))
    t0 = time.perf_counter()
    for _ in range(repeats):
        jax.block_until_ready(f(obs))
    return (time.perf_counter() - t0) / repeats


class Runner:
    """The environment of an eval-style config and one compiled rollout per controller."""

    def __init__(self, config) -> None:
        self.config = config
        grasp_fn = grasp_net.grasp_controller(
            str(config.grasp), RobotConfig.finger_torque_limit, config.grasp_checkpoint or None
        )
        self.setup = EpisodeSetup.from_config(config, grasp_fn)
        self.base, self.gains = self.setup.base, self.setup.gains
        self.nominal_ref = pd.load_reference()
        self._gail: dict[str, Any] = {}
        self._pd = plans.pd_policy(self.gains)
        # PD and the config's own GAIL policy share one compiled rollout when both are listed
        self._share = "gail" in names(config, "controllers")
        self._both = None

    def check_serves(self, config) -> None:
        """Raise ``ValueError`` unless ``config`` agrees with the runner's own on every field
        a cell reads (all but :data:`JOB_FIELDS`): :meth:`cell` takes episodes, seed,
        swings, chunk and the environment from the runner's config, not the caller's."""
        mine, theirs = config_dict(self.config), config_dict(config)
        for k in sorted((set(mine) | set(theirs)) - set(JOB_FIELDS)):
            if mine.get(k) != theirs.get(k):
                raise ValueError(
                    f"the runner was built for {k} = {mine.get(k)!r}, the job has {theirs.get(k)!r}"
                )

    def gail(self, controller: str = "gail"):
        """A GAIL policy as ``policy(context, obs, holding)`` (see
        :func:`brachx.learn.gail.gail_policy`)."""
        if controller not in self._gail:
            ckpt = controller[5:] if controller.startswith("gail@") else self.config.gail_checkpoint
            self._gail[controller] = gail.gail_policy(
                ckpt, self.gains.kd, float(self.config.gail_handover)
            )
        return self._gail[controller]

    def _one_program(self, controller: str, policy, pp, cell) -> tuple[Any, Any, Any]:
        """(policy, parameters, policy axes) for :func:`brachx.eval.rollouts.run`.

        With ``gail`` among the config's controllers, ``pd``, ``pd_nominal`` and ``gail``
        go through one :func:`brachx.eval.rollouts.switched_policy`, so their cells run one
        compiled program instead of two; the branch not taken gets the nominal plans or the
        episodes' contexts as placeholders.  ``gail@DIR`` keeps a program of its own.
        """
        if not self._share or controller.startswith("gail@"):
            return policy, pp, 0
        if self._both is None:
            self._both = rollouts.switched_policy((self._pd, self.gail("gail")))
        is_gail = controller == "gail"
        n = len(cell.cfgs)
        refs = plans.nominal_references(self.nominal_ref, n) if is_gail else pp
        ctx = pp if is_gail else gail.contexts(cell.cfgs)
        return self._both, (jnp.int32(int(is_gail)), (refs, ctx)), (None, (0, 0))

    def cell(
        self, controller: str, scale: float, angles_only: bool | None = None, progress=None
    ) -> dict[str, Any]:
        """Evaluate one (controller, scale) cell: the summary, ``per_episode`` (each episode's
        outcome, :func:`brachx.eval.rollouts.per_episode`) and ``timings``.  ``progress``
        is called with the episodes of each chunk as it finishes."""
        c = self.config
        angles_only = bool(c.angles_only) if angles_only is None else angles_only
        cell = self.setup.cell(int(c.episodes), scale, int(c.seed), angles_only)
        info: dict[str, Any] = {}
        n = len(cell.cfgs)
        if controller in ("pd", "pd_nominal"):
            if controller == "pd":
                refs, conv, tim = plans.plan_references(cell.cfgs, cell.q0, hand_b=c.plan_model)
                info["plans_converged"] = int(conv.all(axis=1).sum())
                info["compute_s_per_trajectory"] = tim["per_trajectory_ms"] / 1e3
            else:
                refs = plans.nominal_references(self.nominal_ref, n)
                conv = np.ones((n, 2), bool)
                info["compute_s_per_trajectory"] = float("nan")  # one offline solve for all
            policy, pp = self._pd, refs
        else:
            policy, pp = self.gail(controller), gail.contexts(cell.cfgs)
            conv = np.ones((n, 2), bool)
        policy, pp, axes = self._one_program(controller, policy, pp, cell)
        res, timings = rollouts.run(
            cell.env,
            policy,
            pp,
            axes,
            self.gains,
            cell.mx,
            cell.axes,
            cell.q0,
            int(c.swings),
            int(c.chunk),
            progress,
        )
        # An episode without a converged plan is a failure of its first swing ("no plan").
        no_plan = ~conv.all(axis=1)
        res["success"][no_plan] = False
        summary = rollouts.summarize(res, int(c.swings))
        summary["no_plan"] = int(no_plan.sum())
        summary["per_episode"] = rollouts.per_episode(res, int(c.swings))
        summary.update(info)
        summary["timings"] = timings
        return summary
