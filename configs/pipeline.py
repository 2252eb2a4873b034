"""The whole training pipeline from nothing: ``python train.py --config=configs/pipeline.py
--workdir=DIR``: experts -> GAIL -> full-model fine-tune -> Table 1.

The training fields are the gail job's (``configs/gail.py``); the stages' other settings
are their config files' (``configs/experts.py``, ``configs/gail_finetune.py``,
``configs/table1.py``), read by :func:`brachx.jobs.ablation.composed_defaults` so that they
cannot drift apart.  See brachx/jobs/pipeline.py and docs/gail.md ("The whole pipeline in
one command").
"""

import ml_collections

from brachx.jobs.ablation import composed_defaults

SHIPPED_EXPERTS = 1024  # the size of the shipped expert set, brachx/data/experts.npz [-]


def get_config() -> ml_collections.ConfigDict:
    """Default settings of the ``pipeline`` job; override with ``--config.<field>=value``."""
    c = composed_defaults("pipeline")
    c.num_experts = SHIPPED_EXPERTS  # perturbed experts the first stage solves [-]
    c.eval_controllers = "pd,gail"  # Table 1's columns; gail is the pipeline's policy
    return c
