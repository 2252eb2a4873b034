"""GAIL for the swing policy (paper Sec. 3.2 item 2, Sec. 4.1), with the extensions that make
it work on the full model.

Modules: :mod:`~brachx.learn.gail.settings` (every default of a run),
:mod:`~brachx.learn.gail.networks` (policy and discriminator MLPs, :class:`GailPolicy`),
:mod:`~brachx.learn.gail.dagger` (the experts' feedback law for DAgger labels),
:mod:`~brachx.learn.gail.inputs` (expert pairs, robot pool),
:mod:`~brachx.learn.gail.train` (the pure trainer), :mod:`~brachx.learn.gail.evaluate`
(deterministic swings in the training model), :mod:`~brachx.learn.gail.checkpoint`
(export, load), :mod:`~brachx.learn.gail.controller` (the policy as the full model's
swing controller) and :mod:`~brachx.learn.gail.finetune` (DAgger on the full model).

The names below are the public API, importable from ``brachx.learn.gail`` directly.
"""

from brachx.learn.gail.checkpoint import load_policy, policy_meta, save_policy
from brachx.learn.gail.controller import (
    bound_policy,
    contexts,
    elbow_torque,
    gail_policy,
    gail_swing,
    net_policy,
)
from brachx.learn.gail.dagger import Dagger, ExpertLaw, expert_law, expert_torque, make_dagger
from brachx.learn.gail.evaluate import evaluate
from brachx.learn.gail.inputs import ExpertPairs, build_pool, expert_pairs, experts_path
from brachx.learn.gail.networks import MLP, OBS_NAMES, GailPolicy, unit_scale
from brachx.learn.gail.settings import PAPER_VERSION, Settings
from brachx.learn.gail.train import Trainer, TrainState, discounted_returns, make_trainer

__all__ = [
    "MLP",
    "OBS_NAMES",
    "PAPER_VERSION",
    "Dagger",
    "ExpertLaw",
    "ExpertPairs",
    "GailPolicy",
    "Settings",
    "TrainState",
    "Trainer",
    "bound_policy",
    "build_pool",
    "contexts",
    "discounted_returns",
    "elbow_torque",
    "evaluate",
    "expert_law",
    "expert_pairs",
    "expert_torque",
    "experts_path",
    "gail_policy",
    "gail_swing",
    "load_policy",
    "make_dagger",
    "make_trainer",
    "net_policy",
    "policy_meta",
    "save_policy",
    "unit_scale",
]
