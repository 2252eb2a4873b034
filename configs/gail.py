"""GAIL swing policy (paper Sec. 3.2, 4.1): ``python train.py --config=configs/gail.py``.

The run's fields are those of :class:`brachx.learn.gail.settings.Settings`, where each
default, unit and meaning is written once (the recommended run: the paper's networks and
loop plus robot inputs, behaviour cloning, DAgger and an arrival bonus, on the shipped 1024
experts); the job's own fields (``experts_path``, checkpoints, logging) are
:data:`brachx.jobs.gail.JOB_FIELDS`.  The plain paper version sets the fields of
:data:`brachx.learn.gail.settings.PAPER_VERSION` (``--config.robot_inputs=False
--config.bc_steps=0 ...``, docs/gail.md), on 70 experts.
"""

import ml_collections

from brachx.jobs.gail import JOB_FIELDS
from brachx.learn.gail.settings import Settings
from brachx.utils.configs import config_from


def get_config() -> ml_collections.ConfigDict:
    """Default settings of the ``gail`` job; override with ``--config.<field>=value``."""
    return config_from(Settings(), **JOB_FIELDS)
