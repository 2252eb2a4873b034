"""Batch evaluation on the full model: ``python eval.py --config=configs/eval.py --workdir=DIR``.

Every (controller, scale) cell is one jit-compiled, vmapped MJX batch; see
brachx/eval_grid.py and docs/evaluation.md.  The defaults are the issue-4
perturbation sweep for PD.
"""

import ml_collections


def get_config() -> ml_collections.ConfigDict:
    """Default settings of the ``eval`` job; override with ``--config.<field>=value``."""
    c = ml_collections.ConfigDict()
    c.job = "eval"  # which job eval.py runs
    c.controllers = "pd"  # comma-separated: pd (re-planned), pd_nominal, gail
    c.scales = "0,0.5,1,1.5,2"  # perturbation sizes, x the expert ranges [-]
    c.angles_only = False  # True: perturb only the start angles (recovery test)
    c.episodes = 256  # episodes per cell [-]
    c.swings = 2  # swings per episode [-]
    c.seed = 0  # PRNG seed of the perturbations (the same robots for every controller)
    c.chunk = 128  # episodes per vmapped call [-]
    c.bar_count = 6  # bars in the row (raised to swings + 3 if too few) [-]
    c.grasp = "regressor"  # grasp controller: regressor (the MLP) or teacher (scripted)
    c.grasp_checkpoint = "checkpoints/grasp_net"  # Orbax checkpoint of the regressor
    c.gail_checkpoint = "checkpoints/gail"  # Orbax checkpoint of the GAIL policy
    # the GAIL policy drives the elbow until this time into the swing; after it (the hold)
    # the elbow is only damped, -kd * dq2 [s]
    c.gail_handover = 1.0
    # after the handover: "damp" (-kd * dq2 only), "hold" (the policy with its time input
    # held at gail_handover) or "posture" (PD kp, kd on the catch posture's elbow angle)
    c.gail_after = "damp"
    c.kp = 40.0  # PD stiffness of Eq. (7) on the elbow [N m / rad]
    c.kd = 2.0  # PD damping of Eq. (7) [N m s / rad]
    c.hold_time = 1.0  # both hands hold this long before the old hand lets go [s]
    c.plan_model = "servo"  # swing model of the PD plans: servo (as the full model), upright, rigid
    c.release_tilt_deg = 30.0  # forward tilt of the released hand early in a swing; 0 = none [deg]
    c.trigger_radius = 0.10  # grasp trigger distance of the swinging hand to its bar [m]
    c.check_time = 1.0  # success: the new hand keeps its bar this long after the release [s]
    c.fall_distance = 0.08  # grasp point this far from the bar axis: the bar is out of the hand [m]
    c.max_slip = 0.03  # success: grasp-point travel over the hold check below this [m]
    c.max_slip_roll = 1.0  # success: hand roll around the bar over the hold check below this [rad]
    return c
