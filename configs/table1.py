"""The paper's Table 1 beside ours: ``python eval.py --config=configs/table1.py --workdir=DIR``.

Per-swing metrics of PD and GAIL side by side with the paper's numbers; see
brachx/jobs/table1.py and docs/evaluation.md.  Every field not set here is the eval
job's (configs/eval.py), so the two jobs cannot drift apart.
"""

from pathlib import Path

import ml_collections

from brachx.utils.configs import load_config


def _eval_config() -> ml_collections.ConfigDict:
    return load_config(Path(__file__).with_name("eval.py"))


def get_config() -> ml_collections.ConfigDict:
    """Default settings of the ``table1`` job; override with ``--config.<field>=value``."""
    c = _eval_config()
    c.job = "table1"  # which job eval.py runs
    # comma-separated: pd (re-planned), pd_nominal, gail (the shipped policy), gail@DIR; the
    # defaults add the GAIL job without the full-model fine-tune and the plain paper version
    c.controllers = (
        "pd,pd_nominal,gail,gail@checkpoints/gail_pre_finetune,gail@checkpoints/gail_plain"
    )
    c.scales = "1,1.5"  # robot-and-angle perturbation cells, x the expert ranges [-]
    c.recovery_scales = "2"  # start-angle-only perturbations (recovery), x the training range [-]
    c.angles_only = False  # unused by table1 (its recovery cells perturb the angles only)
    c.swings = 1  # swings per episode (Table 1 is per swing) [-]
    return c
