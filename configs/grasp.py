"""Learned grasp controller (paper Sec. 3.2 item 3): ``python -m brachx.grasp_net --workdir DIR``.

Collects the scripted teacher's successful grasp scenarios in MuJoCo C, trains
the MLP regressor and compares the two on held-out scenarios; see docs/grasp.md.
"""

import ml_collections


def get_config() -> ml_collections.ConfigDict:
    """Default settings of the ``grasp`` job; override with ``--config.<field>=value``."""
    c = ml_collections.ConfigDict()
    c.job = "grasp"  # which job train.py runs
    c.seed = 0  # PRNG seed of the scenarios and of the network's training
    # --- scenarios (brachx.grasp_data.ScenarioRanges; every draw uniform) ----------------
    c.num_train_scenarios = 256  # teacher scenarios for training data [-]
    c.num_val_scenarios = 128  # held-out scenarios: validation MSE and success rates [-]
    c.bar_radius_min = 0.015  # bar radius range; the hand is built for 0.02 m [m]
    c.bar_radius_max = 0.03  # [m]
    c.offset_x_min = 0.0  # bar offset from the grasp point away from the palm [m]
    c.offset_x_max = 0.01  # (negative would start the bar inside the palm) [m]
    c.offset_z = 0.01  # bar offset along the fingers, +-offset_z [m]
    c.finger_q_noise = 0.15  # open finger posture + U(-a, a), clipped to the joint ranges [rad]
    c.finger_dq_noise = 1.0  # finger velocities U(-a, a) when closing starts [rad/s]
    c.arm_q_noise_deg = 10.0  # arm posture (q1, q2) = start posture + U(-a, a) [deg]
    c.arm_dq_range = 2.0  # arm velocities U(-a, a) when the robot is released [rad/s]
    # --- one scenario (brachx.grasp_data.EpisodeSettings) --------------------------------
    c.close_time = 0.8  # robot held while the hand closes on the bar [s]
    c.hold_time = 1.0  # robot released, hanging and swinging from the hand [s]
    c.settle_time = 0.1  # after release the bar seats itself in the hook; slip counts after [s]
    c.max_slip = 0.01  # success: grasp-point displacement after settling below this [m]
    c.record_every = 2  # keep every k-th 2 ms control step as a training sample [-]
    c.chunk = 32  # scenarios simulated in lockstep (batch of the controller call) [-]
    # --- network and training (brachx.grasp_net.TrainSettings) ---------------------------
    c.hidden = (64, 64)  # hidden layer widths, ReLU (paper: two layers of 64) [-]
    c.learning_rate = 1e-3  # Adam step size [-]
    c.epochs = 60  # passes over the training samples [-]
    c.batch_size = 512  # samples per Adam step [-]
    c.checkpoint_dir = ""  # where to write the checkpoint; "" = <workdir>/grasp_net
    return c
