"""Learned grasp controller (paper Sec. 3.2 item 3): ``python train.py --config=configs/grasp.py``.

Collects the scripted teacher's successful grasp scenarios in MuJoCo C, trains the MLP
regressor and compares the two on held-out scenarios; see docs/grasp.md.  The scenario,
episode and training fields (``bar_radius_min`` ... ``batch_size``) take their defaults,
units and meanings from :func:`brachx.jobs.grasp.default_config_fields`
(``ScenarioRanges``, ``EpisodeSettings``, ``TrainSettings``).
"""

import ml_collections

from brachx.jobs.grasp import default_config_fields


def get_config() -> ml_collections.ConfigDict:
    """Default settings of the ``grasp`` job; override with ``--config.<field>=value``."""
    c = ml_collections.ConfigDict()
    c.job = "grasp"  # which job train.py runs
    c.seed = 0  # PRNG seed of the scenarios and of the network's training
    c.num_train_scenarios = 256  # teacher scenarios for training data [-]
    c.num_val_scenarios = 128  # held-out scenarios: validation MSE and success rates [-]
    c.update(default_config_fields())
    c.checkpoint_dir = ""  # where to write the checkpoint; "" = <workdir>/grasp_net
    return c
