"""Evaluation cells: a controller on a batch of perturbed full-model robots, summarised.

Controllers (by name):

* ``pd``          paper Eq. (7) tracking a plan re-optimised for every episode's robot and
                  start (:func:`brachx.control.plans.plan_references`);
* ``pd_nominal``  the same PD tracking the one nominal plan (what an offline plan gives a
                  robot it was not made for);
* ``gail``        the learned swing policy of the config's ``gail_checkpoint``;
* ``gail@DIR``    the learned swing policy of the checkpoint ``DIR`` (to put variants, e.g.
                  the plain paper version, in one table).

:class:`Runner` holds the job's :class:`brachx.envs.episodes.EpisodeSetup` and the compiled
rollouts of its controllers: PD, PD nominal and every GAIL policy of one network
architecture share one (:func:`brachx.eval.rollouts.switched_policy` over PD and
:func:`brachx.learn.gail.net_policy`, the network a parameter), so a job compiles one
full-model program per architecture listed; every cell (any perturbation size, angles only
or robots too) runs the same compiled program.  A job that lists no GAIL policy compiles
the same switched program, with the ``gail_checkpoint``'s network as a placeholder for the
branch it never takes, so PD-only and GAIL jobs of the same sizes compile one program and
the persistent compilation cache (set up in :mod:`brachx`) serves it to both.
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
from brachx.learn.gail.checkpoint import read_policy_meta
from brachx.robot.config import RobotConfig
from brachx.utils.configs import config_dict, names
from brachx.utils.errors import CheckpointError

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


def _placeholder(config) -> str | None:
    """``"gail"`` if the config's ``gail_checkpoint`` is a readable policy (its network then
    stands in for the GAIL branch of a PD-only job's program), else None (PD alone)."""
    try:
        read_policy_meta(config.gail_checkpoint)
    except CheckpointError:
        return None
    return "gail"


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
        self._nets: dict[str, Any] = {}
        self._pd = plans.pd_policy(self.gains)
        # PD and the GAIL policies share compiled rollouts: PD joins the program of the
        # first GAIL policy listed, or, with none listed, that of the config's
        # gail_checkpoint (a placeholder it never runs), so that a PD-only job compiles
        # the same program as a GAIL job of the same sizes and the persistent compilation
        # cache serves one to the other
        listed = [n for n in names(config, "controllers") if n.startswith("gail")]
        self._lead = listed[0] if listed else _placeholder(config)
        self._programs: dict[Any, Any] = {}  # network pytree structure -> switched policy
        self._cells: dict[tuple[float, bool], Any] = {}  # prepared (scale, angles_only) -> robots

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

    def _checkpoint(self, controller: str) -> str:
        return controller[5:] if controller.startswith("gail@") else self.config.gail_checkpoint

    def gail(self, controller: str = "gail"):
        """A GAIL policy as ``policy(context, obs, holding)`` (see
        :func:`brachx.learn.gail.gail_policy`)."""
        if controller not in self._gail:
            self._gail[controller] = gail.bound_policy(  # the one load of its checkpoint
                self.net(controller), self.gains.kd, float(self.config.gail_handover), self.gains
            )
        return self._gail[controller]

    def net(self, controller: str) -> gail.GailPolicy:
        """The policy network of a GAIL controller (``gail`` or ``gail@DIR``), loaded once."""
        if controller not in self._nets:
            self._nets[controller] = gail.load_policy(self._checkpoint(controller))
        return self._nets[controller]

    def _one_program(self, controller: str, policy, pp, cell) -> tuple[Any, Any, Any]:
        """(policy, parameters, policy axes) for :func:`brachx.eval.rollouts.run`.

        With a GAIL policy among the config's controllers (or a readable
        ``gail_checkpoint`` standing in), ``pd``, ``pd_nominal`` and every GAIL policy whose
        network has the same widths and inputs go through one
        :func:`brachx.eval.rollouts.switched_policy` of PD and
        :func:`brachx.learn.gail.net_policy`, the network passed as a parameter shared by
        the cell's episodes; the branch not taken gets placeholders (the nominal plans, the
        first listed GAIL network, the episodes' contexts).  Their cells run one compiled
        program, whatever their torque scales (:func:`brachx.learn.gail.unit_scale`); a GAIL
        network of another structure (widths, inputs) gets a program of its own.
        """
        if self._lead is None:
            return policy, pp, 0
        is_gail = controller.startswith("gail")
        # the scale folded into the weights: policies that differ in it share the program
        net = gail.unit_scale(self.net(controller if is_gail else self._lead))
        group = jax.tree.structure(net)
        if group not in self._programs:
            learned = gail.net_policy(self.gains.kd, float(self.config.gail_handover), self.gains)
            self._programs[group] = rollouts.switched_policy((self._pd, learned))
        n = len(cell.cfgs)
        refs = plans.nominal_references(self.nominal_ref, n) if is_gail else pp
        ctx = pp if is_gail else gail.contexts(cell.cfgs)
        params = (jnp.int32(int(is_gail)), (refs, (net, ctx)))
        return self._programs[group], params, (None, (0, (None, 0)))

    def _cell(self, scale: float, angles_only: bool | None = None, keep: bool = False):
        """The robots of the (scale, angles_only) cell: the ones :meth:`prepare` built and
        kept (handed over once, so a job holds no more cells than before), else new ones."""
        c = self.config
        angles_only = bool(c.angles_only) if angles_only is None else angles_only
        key = (float(scale), angles_only)
        cell = self._cells.pop(key, None)
        if cell is None:
            cell = self.setup.cell(int(c.episodes), scale, int(c.seed), angles_only)
        if keep:
            self._cells[key] = cell
        return cell

    def prepare(self, controller: str, scale: float, angles_only: bool | None = None) -> None:
        """Start compiling the rollout of a (controller, scale) cell in a background thread
        (:func:`brachx.eval.rollouts.prepare`), with nominal plans standing in for PD's
        per-episode plans: a job then solves those plans, or does anything else, while XLA
        compiles, and :meth:`cell` runs the compiled program."""
        cell = self._cell(scale, angles_only, keep=True)
        rollouts.prepare(*self._rollout_args(controller, cell))

    def _rollout_args(self, controller: str, cell, refs: Any = None) -> tuple:
        """The arguments of :func:`brachx.eval.rollouts.run` (and ``prepare``) for a cell:
        env, policy, its parameters and axes, gains, robots, starts, swings, chunk.  ``refs``
        are PD's plans; without them the nominal plan (``pd_nominal``'s, and the stand-in for
        ``pd``'s while they solve)."""
        c = self.config
        if controller.startswith("gail"):
            # with a GAIL policy listed, _one_program passes the network as a parameter
            policy = self.gail(controller) if self._lead is None else None
            pp = gail.contexts(cell.cfgs)
        else:
            n = len(cell.cfgs)
            policy = self._pd
            pp = plans.nominal_references(self.nominal_ref, n) if refs is None else refs
        policy, pp, axes = self._one_program(controller, policy, pp, cell)
        return (
            cell.env, policy, pp, axes, self.gains, cell.mx, cell.axes, cell.q0,
            int(c.swings), int(c.chunk),
        )  # fmt: skip

    def cell(
        self, controller: str, scale: float, angles_only: bool | None = None, progress=None
    ) -> dict[str, Any]:
        """Evaluate one (controller, scale) cell: the summary, ``per_episode`` (each episode's
        outcome, :func:`brachx.eval.rollouts.per_episode`) and ``timings``.  ``progress``
        is called with the episodes of each chunk as it finishes."""
        c = self.config
        cell = self._cell(scale, angles_only)
        info: dict[str, Any] = {}
        n = len(cell.cfgs)
        refs, conv = None, np.ones((n, 2), bool)
        if controller == "pd":
            rollouts.prepare(*self._rollout_args(controller, cell))  # compiles while plans solve
            refs, conv, tim = plans.plan_references(cell.cfgs, cell.q0, hand_b=c.plan_model)
            info["plans_converged"] = int(conv.all(axis=1).sum())
            info["compute_s_per_trajectory"] = tim["per_trajectory_ms"] / 1e3
        elif controller == "pd_nominal":
            info["compute_s_per_trajectory"] = float("nan")  # one offline solve for all
        res, timings = rollouts.run(*self._rollout_args(controller, cell, refs), progress)
        # An episode without a converged plan is a failure of its first swing ("no plan").
        no_plan = ~conv.all(axis=1)
        res["success"][no_plan] = False
        summary = rollouts.summarize(res, int(c.swings))
        summary["no_plan"] = int(no_plan.sum())
        summary["per_episode"] = rollouts.per_episode(res, int(c.swings))
        summary.update(info)
        summary["timings"] = timings
        return summary
