"""What each ingredient of the GAIL recipe buys: ``python train.py --config=configs/ablation.py
--workdir=DIR``.

The training fields are the gail job's (``configs/gail.py``), shared by every row; each row of
:data:`brachx.jobs.ablation.ROWS` sets its own over them.  The evaluation is Table 1's
(``configs/table1.py``) with the ``eval_*`` fields, and the shipped row's fine-tune is
``configs/gail_finetune.py``'s with ``finetune_rounds`` and ``finetune_episodes``; their
defaults are read from those files, so they cannot drift apart.  See brachx/jobs/ablation.py
and docs/gail.md ("What each ingredient buys").
"""

from pathlib import Path

import ml_collections

from brachx.jobs.ablation import ROWS, TRAINING_FIELDS
from brachx.utils.configs import load_config

_HERE = Path(__file__).parent


def get_config() -> ml_collections.ConfigDict:
    """Default settings of the ``ablation`` job; override with ``--config.<field>=value``."""
    gail = load_config(_HERE / "gail.py")
    table1 = load_config(_HERE / "table1.py")
    finetune = load_config(_HERE / "gail_finetune.py")
    c = ml_collections.ConfigDict()
    c.job = "ablation"  # which job train.py runs
    for k in (*TRAINING_FIELDS, "experts_path"):
        c[k] = gail[k]
    c.rows = ",".join(ROWS)  # comma-separated rows of brachx.jobs.ablation.ROWS
    c.eval_episodes = table1.episodes  # full-model episodes per cell [-]
    c.eval_seed = table1.seed  # the evaluation's robots and starts (not a training seed) [-]
    c.eval_chunk = table1.chunk  # episodes per compiled batch [-]
    c.eval_scales = table1.scales  # robot-and-angle cells, x the expert ranges [-]
    c.eval_recovery_scales = table1.recovery_scales  # start-angle-only cells, x the range [-]
    c.finetune_rounds = finetune.rounds  # the shipped row's full-model DAgger rounds [-]
    c.finetune_episodes = finetune.episodes  # episodes per scale per round [-]
    return c
