"""DAgger on the full model for a GAIL policy: ``python train.py
--config=configs/gail_finetune.py --workdir=DIR``.

Rolls the policy out on the full model, labels its states with the ``pd`` controller's
torque (a plan re-optimised for each robot) and refits; see brachx/jobs/gail_finetune.py and
docs/gail.md.  Every field not set here is the eval job's (configs/eval.py), so the
episodes are the ones ``eval.py`` runs.
"""

from pathlib import Path

import ml_collections

from brachx.jobs.gail_finetune import COURSE_FIELDS
from brachx.robot.course import CourseSpec
from brachx.utils.configs import load_config


def _eval_config() -> ml_collections.ConfigDict:
    return load_config(Path(__file__).with_name("eval.py"))


def get_config() -> ml_collections.ConfigDict:
    """Default settings of the ``gail_finetune`` job; override with ``--config.<field>=value``."""
    c = _eval_config()
    c.job = "gail_finetune"  # which job train.py runs
    c.controllers = "gail"  # the policy being fine-tuned is config.gail_checkpoint
    # the policy to start from (any GAIL checkpoint); the shipped checkpoints/gail is this
    # job with the defaults on checkpoints/gail_pre_finetune (the gail job's output)
    c.gail_checkpoint = "checkpoints/gail_pre_finetune"
    c.scales = "1,1.5"  # robot-and-angle perturbation sizes of the rollouts, x the ranges [-]
    c.episodes = 128  # episodes per scale per round [-]
    c.swings = 1  # one swing and its hold check (which runs into the next swing) [-]
    c.seed = 1  # robots of round r at scale j: seed + 1000 r + j; 0 is the evaluation's [-]
    c.rounds = 4  # DAgger rounds: roll out, label, aggregate, refit [-]
    c.fit_steps = 3000  # Adam steps per refit, on the whole aggregate [-]
    c.fit_batch = 4096  # labelled states per step [-]
    c.fit_lr = 1e-4  # Adam step size [-]
    c.save_labels = False  # also write the labelled aggregate, <workdir>/labels.npz
    # courses instead of the row (a policy conditioned on the next bar): handholds per
    # episode (0 = one swing of the row) and the course job's gap and height-step ranges
    c.handholds = 0
    c.gap_min = CourseSpec.gap_min  # [m]
    c.gap_max = CourseSpec.gap_max  # [m]
    c.step_min = CourseSpec.step_min  # [m]
    c.step_max = CourseSpec.step_max  # [m]
    # ... and its plans (horizons, departure wedge) and fold tilt, the course job's
    course = load_config(Path(__file__).with_name("course.py"))
    for key in COURSE_FIELDS:
        c[key] = course[key]
    return c
