"""Perturbed expert dataset (paper Sec. 4): ``python train.py --config=configs/experts.py``.

Every field but ``job`` is a field of :class:`brachx.datasets.experts.ExpertSettings`, where
its default, unit and meaning are written once; override any with ``--config.FIELD=value``.
"""

import ml_collections

from brachx.datasets.experts import ExpertSettings
from brachx.utils.configs import config_from


def get_config() -> ml_collections.ConfigDict:
    """Default settings of the ``experts`` job."""
    return config_from(ExpertSettings(), job="experts")  # job: which job train.py runs
