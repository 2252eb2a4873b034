"""The paper's Table 1 beside ours: ``python eval.py --config=configs/table1.py --workdir=DIR``.

Per-swing metrics of PD and GAIL side by side with the paper's numbers; see
brachx/table1.py and docs/evaluation.md.
"""

import ml_collections


def get_config() -> ml_collections.ConfigDict:
    """Default settings of the ``table1`` job; override with ``--config.<field>=value``."""
    c = ml_collections.ConfigDict()
    c.job = "table1"  # which job eval.py runs
    c.controllers = "pd,pd_nominal,gail"  # comma-separated: pd (re-planned), pd_nominal, gail
    c.scales = "1,1.5"  # robot-and-angle perturbation cells, x the expert ranges [-]
    c.recovery_scales = "2"  # start-angle-only perturbations (recovery), x the training range [-]
    c.angles_only = False  # unused by table1 (its recovery cells perturb the angles only)
    c.episodes = 256  # episodes per cell [-]
    c.swings = 1  # swings per episode (Table 1 is per swing) [-]
    c.seed = 0  # PRNG seed of the perturbations (the same robots for every controller)
    c.chunk = 128  # episodes per vmapped call [-]
    c.bar_count = 6  # bars in the row (raised to swings + 3 if too few) [-]
    c.grasp = "regressor"  # grasp controller: regressor (the MLP) or teacher (scripted)
    c.grasp_checkpoint = "checkpoints/grasp_net"  # Orbax checkpoint of the regressor
    c.gail_checkpoint = "checkpoints/gail"  # Orbax checkpoint of the GAIL policy
    c.kp = 40.0  # PD stiffness of Eq. (7) on the elbow [N m / rad]
    c.kd = 2.0  # PD damping of Eq. (7) [N m s / rad]
    c.hold_time = 1.0  # both hands hold this long before the old hand lets go [s]
    c.trigger_radius = 0.10  # grasp trigger distance of the swinging hand to its bar [m]
    c.check_time = 1.0  # success: the new hand keeps its bar this long after the release [s]
    c.fall_distance = 0.08  # grasp point this far from the bar axis: the bar is out of the hand [m]
    c.max_slip = 0.03  # success: grasp-point travel over the hold check below this [m]
    c.max_slip_roll = 1.0  # success: hand roll around the bar over the hold check below this [rad]
    return c
