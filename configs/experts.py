"""Perturbed expert dataset (paper Sec. 4): ``python train.py --config=configs/experts.py``."""

import ml_collections


def get_config() -> ml_collections.ConfigDict:
    """Default settings of the ``experts`` job; override with ``--config.<field>=value``."""
    c = ml_collections.ConfigDict()
    c.job = "experts"  # which job train.py runs
    c.num_experts = 70  # K perturbed robots and starts (paper: 70)
    c.seed = 0  # PRNG seed of the perturbations
    c.mass_range = 0.2  # link masses x U(1 - r, 1 + r) [-]
    c.length_range = 0.03  # link lengths + U(-r, r) [m]
    c.angle_range_deg = 10.0  # initial (q1, q2) + U(-r, r) [deg]
    c.horizon = 0.8  # swing duration T [s]
    c.num_nodes = 41  # collocation nodes N [-]
    c.torque_limit = 0.0  # NLP torque bound [N m]; 0 = RobotConfig.elbow_torque_limit
    c.kp = 60.0  # PD proportional gain of Eq. (7) [N m / rad]
    c.kd = 3.0  # PD derivative gain of Eq. (7) [N m s / rad]
    c.max_iterations = 400  # solver iterations (the servo model's approach wedge needs ~180) [-]
    c.warm_start = True  # start every perturbed NLP from the nominal solution (else a line)
    c.retry = True  # re-solve failures from the line, then from the nearest converged problem
    # swing model's swinging hand: "servo" (on its servoed wrist, as in the full model),
    # "upright" (a point mass at the wrist) or "rigid"
    c.hand_b = "servo"
    return c
