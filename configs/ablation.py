"""What each ingredient of the GAIL recipe buys: ``python train.py --config=configs/ablation.py
--workdir=DIR``.

The training fields are the gail job's (``configs/gail.py``), shared by every row; each row of
:data:`brachx.jobs.ablation.ROWS` sets its own over them.  The evaluation is Table 1's
(``configs/table1.py``) with the ``eval_*`` fields, and the shipped row's fine-tune is
``configs/gail_finetune.py``'s with ``finetune_rounds`` and ``finetune_episodes``; their
defaults are read from those files (:func:`brachx.jobs.ablation.composed_defaults`), so they
cannot drift apart.  See brachx/jobs/ablation.py and docs/gail.md ("The ablation job").
"""

from pathlib import Path

import ml_collections

from brachx.jobs.ablation import ROWS, composed_defaults
from brachx.jobs.gail import JOB_FIELDS
from brachx.utils.configs import load_config


def get_config() -> ml_collections.ConfigDict:
    """Default settings of the ``ablation`` job; override with ``--config.<field>=value``."""
    table1 = load_config(Path(__file__).with_name("table1.py"))
    c = composed_defaults("ablation")
    c.experts_path = JOB_FIELDS["experts_path"]  # expert dataset (the gail job's default)
    c.rows = ",".join(ROWS)  # comma-separated rows of brachx.jobs.ablation.ROWS
    c.eval_scales = table1.scales  # robot-and-angle cells, x the expert ranges [-]
    c.eval_recovery_scales = table1.recovery_scales  # start-angle-only cells, x the range [-]
    return c
