"""GAIL swing policy (paper Sec. 3.2, 4.1).

``python train.py --config=configs/gail.py --workdir=DIR`` (or ``python -m brachx.gail``).

Defaults are the recommended run (paper networks and loop plus robot inputs, a
behaviour-cloning and DAgger warm start, the DAgger regression during GAIL and an arrival
bonus), on the shipped 1024 experts.  The plain paper version:
``--config.robot_inputs=False --config.bc_steps=0 --config.bc_coef=0
--config.dagger_rounds=0 --config.dagger_coef=0 --config.arrival_weight=0
--config.energy_weight=0 --config.curriculum_epochs=0 --config.noise_corr_time=0``, on 70
experts (``--config.experts_path=...``).  See docs/gail.md.
"""

import ml_collections


def get_config() -> ml_collections.ConfigDict:
    """Default settings of the ``gail`` job; override with ``--config.<field>=value``."""
    c = ml_collections.ConfigDict()
    c.job = "gail"  # which job train.py runs
    c.seed = 0  # PRNG seed of network init, rollouts and minibatches
    c.experts_path = ""  # expert dataset (.npz); "" = the shipped brachx/data/experts.npz (1024)
    # --- run length, logging, checkpoints ------------------------------------------------
    c.epochs = 400  # training epochs (paper: 400) [-]
    c.checkpoint_every = 20  # epochs per jitted chunk, Orbax checkpoint and log flush [-]
    c.checkpoint_dir = ""  # exported policy; "" = <workdir>/policy
    c.halt_after_epochs = 0  # stop as if killed after this many epochs (tests); 0 = never
    c.progress = True  # tqdm progress bar
    c.eval_envs = 1024  # deterministic evaluation swings after training (0 = none) [-]
    # --- perturbed robots (paper Sec. 4) -------------------------------------------------
    c.num_envs = 1024  # swings rolled out in parallel per epoch [-]
    c.pool_size = 256  # perturbed robots built once; each epoch samples num_envs from them [-]
    c.pool_seed = 1  # PRNG seed of the pool's mass/length perturbations [-]
    c.mass_range = 0.2  # link masses x U(1 - r, 1 + r) [-]
    c.length_range = 0.03  # link lengths + U(-r, r) [m]
    c.angle_range_deg = 10.0  # initial (q1, q2) + U(-r, r), redrawn every epoch [deg]
    # start velocities (q1, q2) ~ U(low, high), x the curriculum scale; 0 = paper.  Session 3
    # used (-1.8, 0)-(0, 1.8) to stand for the released palm's strike on its old bar; the
    # plans' release floor removed that strike, and with it the kicks made training collapse
    # (docs/gail.md), so they are off
    c.start_speed_low = (0.0, 0.0)  # [rad/s]
    c.start_speed_high = (0.0, 0.0)  # [rad/s]
    c.curriculum_epochs = 150  # perturbations grow linearly to full size over these epochs; 0 = off
    c.curriculum_start = 0.3  # perturbation size at epoch 0 when the curriculum is on [-]
    # --- training model -------------------------------------------------------------------
    c.old_bar_contact = False  # the released palm can strike its old bar (one MJX contact pair)
    c.contact_time = 0.12  # that contact is simulated for this long into each swing [s]
    c.sim_dt = 0.004  # MJX timestep of the swing model in training (the model's own: 0.002) [s]
    c.substeps = 2  # simulation steps per control step (control period 8 ms) [-]
    c.horizon = 1.0  # rollout length: the swing T plus a window to arrive [s]
    c.swing_time = 0.8  # T of the expert swings (GAIL reward only for t < T) [s]
    c.torque_limit = 12.0  # elbow torque safety clip when executed [N m]
    c.success_radius = 0.10  # catch: hand-to-bar distance below this [m]
    c.success_speed = 0.5  # catch: hand speed below this [m/s]
    c.success_early = 0.2  # catch window (and arrival bonus) opens at T - this [s]
    # --- networks (paper: two hidden layers of 128, ReLU, Gaussian output) ---------------
    c.hidden = (128, 128)  # policy hidden widths [-]
    # policy and discriminator also see the robot's link lengths and masses (input 9-D, not
    # the paper's 5-D [t, q, dq]); False = paper
    c.robot_inputs = True
    c.disc_hidden = (128, 128)  # discriminator hidden widths [-]
    c.init_std = 0.1  # initial exploration std of the torque [N m]
    c.noise_corr_time = 0.1  # exploration noise is AR(1) with this correlation time; 0 = white [s]
    c.min_std = 0.02  # floor of the learned std [N m]
    # --- optimisation ----------------------------------------------------------------------
    c.policy_lr = 3e-5  # Adam step size of the policy [-]
    c.disc_lr = 3e-4  # Adam step size of the discriminator [-]
    c.disc_steps = 4  # discriminator Adam steps per epoch [-]
    c.disc_batch = 4096  # expert and policy pairs per discriminator step (each) [-]
    c.pg_steps = 4  # REINFORCE Adam steps per epoch [-]
    c.pg_batch = 16384  # (state, action) samples per REINFORCE step [-]
    c.gamma = 0.98  # discount of the returns (per 8 ms control step) [-]
    c.entropy_coef = 1e-3  # entropy bonus of the Gaussian policy [-]
    # --- reward ---------------------------------------------------------------------------
    c.reward_type = (
        "softplus"  # GAIL reward: "softplus" = -log(1 - D), "logit" = log D - log(1 - D)
    )
    c.gail_weight = 1.0  # weight of the discriminator reward [-]
    c.arrival_weight = 10.0  # bonus exp(-(d/r)^2 - (v/v0)^2) near the bar, slow; 0 = paper [-]
    c.arrival_radius = 0.05  # r of the arrival bonus [m]
    c.arrival_speed = 0.5  # v0 of the arrival bonus [m/s]
    c.energy_weight = 0.0  # penalty per joule of |tau dq2| dt; 0 = off [1/J]
    # --- behaviour-cloning warm start (beyond the paper; 0 steps = off) ------------------
    c.bc_steps = 2000  # Adam steps regressing the policy mean on expert (state, torque) [-]
    c.bc_batch = 1024  # pairs per step [-]
    c.bc_lr = 1e-3  # Adam step size [-]
    c.bc_coef = 1.0  # weight of the same regression during GAIL (stabiliser); 0 = paper [-]
    # --- DAgger relabelling (beyond the paper; 0 = off) ----------------------------------
    # The experts are PD trackers of per-robot plans, so their torque is known in any state;
    # roll the policy out on the experts' robots from their starts, label the visited states
    # with the expert's torque, aggregate and refit (warm start), and keep that regression as
    # an extra policy loss during GAIL
    c.dagger_rounds = 8  # warm-start rounds after behaviour cloning; 0 = paper [-]
    c.dagger_envs = 1024  # swings rolled out per round [-]
    c.dagger_steps = 500  # Adam steps (bc_lr, bc_batch) on the aggregate per round [-]
    c.dagger_coef = 1.0  # weight of the relabelled regression in every policy step; 0 = paper [-]
    c.dagger_loop_envs = 256  # expert-robot swings per epoch for that regression [-]
    return c
