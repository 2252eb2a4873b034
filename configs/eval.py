"""Batch evaluation on the full model: ``python eval.py --config=configs/eval.py --workdir=DIR``.

Every (controller, scale) cell is one jit-compiled, vmapped MJX batch (brachx/jobs/eval.py,
docs/evaluation.md).  The controller and success-test fields take their defaults from the
code that uses them (brachx.control.brachiation, brachx.envs.brachiation.EnvSpec), so
they are written once.
"""

import ml_collections

from brachx.control import brachiation as br
from brachx.envs.brachiation import EnvSpec
from brachx.learn.gail.controller import DEFAULT_HANDOVER
from brachx.robot import servo
from brachx.robot.config import RobotConfig
from brachx.robot.swing_model import DEFAULT_HAND_B


def get_config() -> ml_collections.ConfigDict:
    """Default settings of the ``eval`` job; override with ``--config.<field>=value``."""
    c = ml_collections.ConfigDict()
    c.job = "eval"  # which job eval.py runs
    c.controllers = "pd"  # comma-separated: pd (re-planned), pd_nominal, gail, gail@DIR
    c.scales = "0,0.5,1,1.5,2"  # perturbation sizes, x the paper's ranges [-]
    c.angles_only = False  # True: perturb only the start angles (recovery test)
    c.episodes = 256  # episodes per cell [-]
    c.swings = 2  # swings per episode [-]
    c.seed = 0  # PRNG seed of the perturbations (the same robots for every controller)
    c.chunk = 128  # episodes per vmapped call [-]
    c.bar_count = RobotConfig.bar_count  # bars in the row (raised to swings + 3 if too few) [-]
    # time constant of the hand-bar contacts [s] (RobotConfig.contact_timeconst, >= 2 x the
    # 2 ms step; docs/model.md, "Contacts")
    c.contact_timeconst = RobotConfig.contact_timeconst
    c.grasp = "regressor"  # grasp controller: regressor (the MLP) or teacher (scripted)
    # checkpoints (paths relative to the repository root, where the commands run)
    c.grasp_checkpoint = "checkpoints/grasp_net"  # Orbax checkpoint of the grasp regressor
    c.gail_checkpoint = "checkpoints/gail"  # Orbax checkpoint of the GAIL policy
    # the GAIL policy drives the elbow until this time into the swing; after it (the hold)
    # the elbow is only damped, -kd * dq2 [s]
    c.gail_handover = DEFAULT_HANDOVER
    c.kp = br.PD_KP  # PD stiffness of Eq. (7) on the elbow [N m / rad]
    c.kd = br.PD_KD  # PD damping of Eq. (7) [N m s / rad]
    c.feedforward = br.FEEDFORWARD  # x the plan's elbow torque added to Eq. (7); 0: pure PD [-]
    # elbow stiffness of PD while both hands hold and the old one lets go [N m / rad]
    c.hold_kp = br.HOLD_KP
    c.hold_time = br.HOLD_TIME  # both hands hold this long before the old hand lets go [s]
    # secure handover: past hold_time the old hand waits until the new grasp point has been
    # within secure_offset of its bar for secure_time, or secure_wait more (0 m: off) [m, s, s]
    c.secure_offset = br.SECURE_OFFSET
    c.secure_time = br.SECURE_TIME
    c.secure_wait = br.SECURE_WAIT
    # re-grasp: with the secure handover on, a grip not seated at hold_time opens for
    # regrasp_open (the elbow stiff at kp on the plan's final pose) and closes again, at most
    # regrasp_tries times per handover (0 s: off; PD and LQR trackers) [s, -]
    c.regrasp_open = br.REGRASP_OPEN
    c.regrasp_tries = br.REGRASP_TRIES
    # holding-hand roll servo: the holding wrist drives that hand's tilt back to upright;
    # 0, 0 leaves it passive (the paper's underactuated swing) [N m / rad, N m s / rad]
    c.roll_kp = br.ROLL_KP
    c.roll_kd = br.ROLL_KD
    c.roll_deadband = br.ROLL_DEADBAND  # roll_kp acts on the tilt beyond +-this [rad]
    c.plan_model = DEFAULT_HAND_B  # swing model of the PD plans: servo, upright or rigid
    c.release_tilt_deg = servo.RELEASE_TILT_DEG  # forward tilt of the released hand [deg]
    c.trigger_radius = br.TRIGGER_RADIUS  # grasp trigger distance of the hand to its bar [m]
    c.trigger_window = br.TRIGGER_WINDOW  # the trigger arms this long before a swing's end [s]
    c.check_time = EnvSpec.check_time  # success: the new hand keeps its bar this long [s]
    c.fall_distance = EnvSpec.fall_distance  # grasp point this far from the bar: dropped [m]
    c.max_slip = EnvSpec.max_slip  # success: grasp-point travel over the hold check [m]
    c.max_slip_roll = EnvSpec.max_slip_roll  # success: hand roll over the hold check [rad]
    return c
