"""Settings of a GAIL run: the one place each default lives (``configs/gail.py`` is built from
these), with the unit and meaning of every field.

The defaults are the recommended run: the paper's networks and loop plus robot inputs, a
behaviour-cloning and DAgger warm start, the DAgger regression during GAIL and an arrival
bonus, on the shipped 1024 experts.  The plain paper version is :data:`PAPER_VERSION` (the
fields it changes), on 70 experts.
"""

from __future__ import annotations

import dataclasses
from typing import Any

from brachx import trajopt
from brachx.envs.swing import BAR_NAMES, CONTEXT_NAMES, OBS_DIM, EnvSettings
from brachx.robot.config import RobotConfig
from brachx.robot.perturb import PAPER_RANGES, Ranges
from brachx.utils.checks import Choice, Flag, Int, Real, Widths, check_fields
from brachx.utils.configs import settings_from

# The fields that turn the recommended run into the paper's GAIL (Sec. 3.2, 4.1).
PAPER_VERSION = {
    "robot_inputs": False,
    "bc_steps": 0,
    "bc_coef": 0.0,
    "dagger_rounds": 0,
    "dagger_coef": 0.0,
    "arrival_weight": 0.0,
    "energy_weight": 0.0,
    "curriculum_epochs": 0,
    "noise_corr_time": 0.0,
}
REWARD_TYPES = ("softplus", "logit")
GENERATORS = ("reinforce", "ppo")
# The domains of the generator's fields: Settings checks them itself (a run built in Python
# is refused as one built from a config), and the gail job's field table includes them.
GENERATOR_FIELDS = {
    "generator": Choice(GENERATORS),
    "ppo_clip": Real(lo=0, lo_open=True, hi=1, hi_open=True),
    "ppo_lambda": Real(lo=0, hi=1),
    "ppo_value_coef": Real(lo=0, hi=1000),
    "ppo_epochs": Int(1, 1000),
    "ppo_minibatch": Int(1, 4_194_304),
    "value_hidden": Widths(),
    "value_lr": Real(lo=0, lo_open=True, hi=1),
    "ppo_normalize_obs": Flag(),
}


@dataclasses.dataclass(frozen=True)
class Settings:
    """Static settings of a GAIL run (hashable: a change recompiles)."""

    seed: int = 0  # PRNG seed of network init, rollouts and minibatches [-]
    epochs: int = 400  # training epochs (paper: 400) [-]
    # --- perturbed robots (paper Sec. 4) -------------------------------------------------
    num_envs: int = 1024  # swings rolled out in parallel per epoch [-]
    pool_size: int = 256  # perturbed robots built once; each epoch samples num_envs of them [-]
    pool_seed: int = 1  # PRNG seed of the pool's mass/length perturbations [-]
    mass_range: float = PAPER_RANGES.mass  # link masses x U(1 - r, 1 + r) [-]
    length_range: float = PAPER_RANGES.length  # link lengths + U(-r, r) [m]
    angle_range_deg: float = PAPER_RANGES.angle_deg  # initial (q1, q2) + U(-r, r), per epoch [deg]
    curriculum_epochs: int = 150  # perturbations grow linearly to full size over these; 0 = off
    curriculum_start: float = 0.3  # perturbation size at epoch 0 with the curriculum [-]
    # --- training model ---------------------------------------------------------------------
    sim_dt: float = 0.004  # MJX timestep of the swing model in training (the model's: 0.002) [s]
    substeps: int = 2  # simulation steps per control step (control period 8 ms) [-]
    horizon: float = 1.0  # rollout length: the swing T plus a window to arrive [s]
    swing_time: float = trajopt.DEFAULT_HORIZON  # T of the expert swings (GAIL reward: t < T) [s]
    torque_limit: float = RobotConfig.elbow_torque_limit  # elbow torque clip when executed [N m]
    success_radius: float = 0.10  # catch: hand-to-bar distance below this [m]
    success_speed: float = 0.5  # catch: hand speed below this [m/s]
    success_early: float = 0.2  # catch window (and arrival bonus) opens at T - this [s]
    # --- networks (paper: two hidden layers of 128, ReLU, Gaussian output) -----------------
    hidden: tuple[int, ...] = (128, 128)  # policy hidden widths [-]
    # policy and discriminator also see the robot's link lengths and masses (9-D input, not
    # the paper's 5-D [t, q, dq]); False = paper
    robot_inputs: bool = True
    # policy and discriminator also see the target bar's offset (dx, dz) from the holding bar
    # after the robot inputs (11-D): the policy conditioned on the next bar, trained on course
    # experts (``targets="course"`` of the experts job); needs robot_inputs
    bar_inputs: bool = False
    disc_hidden: tuple[int, ...] = (128, 128)  # discriminator hidden widths [-]
    init_std: float = 0.1  # initial exploration std of the torque [N m]
    noise_corr_time: float = 0.1  # AR(1) exploration noise correlation time; 0 = white [s]
    min_std: float = 0.02  # floor of the learned std [N m]
    # --- optimisation -------------------------------------------------------------------------
    policy_lr: float = 3e-5  # Adam step size of the policy [-]
    disc_lr: float = 3e-4  # Adam step size of the discriminator [-]
    disc_steps: int = 4  # discriminator Adam steps per epoch [-]
    disc_batch: int = 4096  # expert and policy pairs per discriminator step (each) [-]
    # R1 gradient penalty: this x 0.5 E|grad_x logit|^2 on the (normalised) expert pairs
    # added to the discriminator loss, a stabiliser of adversarial imitation; 0 = off (paper)
    disc_grad_penalty: float = 0.0
    pg_steps: int = 4  # REINFORCE Adam steps per epoch [-]
    pg_batch: int = 16384  # (state, action) samples per REINFORCE step [-]
    gamma: float = 0.98  # discount of the returns (per 8 ms control step) [-]
    entropy_coef: float = 1e-3  # entropy bonus of the Gaussian policy [-]
    # --- reward -------------------------------------------------------------------------------
    reward_type: str = "softplus"  # GAIL reward: "softplus" = -log(1 - D), "logit" = log D/(1-D)
    gail_weight: float = 1.0  # weight of the discriminator reward [-]
    arrival_weight: float = 10.0  # bonus exp(-(d/r)^2 - (v/v0)^2) near the bar, slow; 0 = paper
    arrival_radius: float = 0.05  # r of the arrival bonus [m]
    arrival_speed: float = 0.5  # v0 of the arrival bonus [m/s]
    energy_weight: float = 0.0  # penalty per joule of |tau dq2| dt; 0 = off [1/J]
    # --- behaviour-cloning warm start (beyond the paper; 0 steps = off) --------------------
    bc_steps: int = 2000  # Adam steps regressing the policy mean on expert (state, torque) [-]
    bc_batch: int = 1024  # pairs per step [-]
    bc_lr: float = 1e-3  # Adam step size [-]
    bc_coef: float = 1.0  # weight of the same regression during GAIL (stabiliser); 0 = paper
    # --- DAgger relabelling (beyond the paper; 0 = off) ------------------------------------
    # The experts are PD trackers of per-robot plans, so their torque is known in any state;
    # roll the policy out on the experts' robots from their starts, label the visited states
    # with the expert's torque, aggregate and refit (warm start), and keep that regression as
    # an extra policy loss during GAIL.
    dagger_rounds: int = 8  # warm-start rounds after behaviour cloning; 0 = paper [-]
    dagger_envs: int = 1024  # swings rolled out per round [-]
    dagger_steps: int = 500  # Adam steps (bc_lr, bc_batch) on the aggregate per round [-]
    dagger_coef: float = 1.0  # weight of the relabelled regression in every policy step; 0 = paper
    dagger_loop_envs: int = 256  # expert-robot swings per epoch for that regression [-]
    # --- generator (policy update); "reinforce" = the shipped runs ------------------------
    # "reinforce": pg_steps steps of REINFORCE with a time-step mean baseline; "ppo": the
    # clipped surrogate with GAE advantages and a value network (brachx.learn.gail.ppo,
    # docs/gail.md).  The ppo_* and value_* fields matter only with "ppo".
    generator: str = "reinforce"
    ppo_clip: float = 0.2  # clip epsilon of the probability ratio, in (0, 1) [-]
    ppo_lambda: float = 0.95  # GAE lambda, in [0, 1] [-]
    ppo_value_coef: float = 0.5  # weight of the value loss 0.5 (V - V_target)^2 [-]
    ppo_epochs: int = 4  # passes over the epoch's samples [-]
    ppo_minibatch: int = 16384  # (state, action) samples per PPO Adam step [-]
    value_hidden: tuple[int, ...] = (128, 128)  # value network hidden widths (ReLU) [-]
    value_lr: float = 3e-4  # Adam step size of the value network [-]
    # policy (and value) inputs normalised by running statistics of the rollouts (brax's
    # running_statistics, started at the experts' statistics), else by the experts' [-]
    ppo_normalize_obs: bool = False

    @property
    def uses_dagger(self) -> bool:
        """Whether the run needs the experts' robots and feedback law (DAgger)."""
        return self.dagger_rounds > 0 or self.dagger_coef > 0

    @property
    def context(self) -> tuple[str, ...]:
        """Names of the robot (and bar) inputs appended to [t, q, dq] (empty: the paper's)."""
        return (CONTEXT_NAMES if self.robot_inputs else ()) + (BAR_NAMES if self.bar_inputs else ())

    @property
    def obs_dim(self) -> int:
        """Policy and discriminator state size [-]."""
        return OBS_DIM + len(self.context)

    @property
    def ranges(self) -> Ranges:
        """The perturbation ranges of the pool and of the start angles."""
        return Ranges(self.mass_range, self.length_range, self.angle_range_deg)

    @property
    def env(self) -> EnvSettings:
        return EnvSettings(
            sim_dt=self.sim_dt,
            substeps=self.substeps,
            horizon=self.horizon,
            swing_time=self.swing_time,
            torque_limit=self.torque_limit,
            success_radius=self.success_radius,
            success_speed=self.success_speed,
            success_early=self.success_early,
        )

    @classmethod
    def from_config(cls, config: Any) -> Settings:
        """Settings from a ``configs/gail.py`` ConfigDict (fields of the same names), checked."""
        return settings_from(cls, config).validate()

    def validate(self) -> Settings:
        """``self`` if consistent, else a one-line ValueError naming the field and value."""
        if self.num_envs < 1 or self.pool_size < 1 or self.epochs < 0:
            raise ValueError("num_envs and pool_size must be >= 1 and epochs >= 0")
        if self.bar_inputs and not self.robot_inputs:
            raise ValueError(
                f"config.bar_inputs={self.bar_inputs!r} needs config.robot_inputs=True (the bar"
                " inputs follow the robot inputs)"
            )
        if self.reward_type not in REWARD_TYPES:
            raise ValueError(f"reward_type {self.reward_type!r}: choose one of {REWARD_TYPES}")
        if self.horizon < self.swing_time or self.env.num_steps < 2:
            raise ValueError("horizon must be >= swing_time and hold >= 2 control steps")
        if self.dagger_rounds < 0 or self.dagger_steps < 0 or self.dagger_coef < 0:
            raise ValueError(
                f"dagger_rounds = {self.dagger_rounds}, dagger_steps = {self.dagger_steps} and"
                f" dagger_coef = {self.dagger_coef} must be >= 0"
            )
        if self.uses_dagger and (self.dagger_envs < 1 or self.dagger_loop_envs < 1):
            raise ValueError(
                f"dagger_envs = {self.dagger_envs} and dagger_loop_envs ="
                f" {self.dagger_loop_envs} must be >= 1"
            )
        self._validate_generator()
        return self

    def _validate_generator(self) -> None:
        check_fields(dataclasses.asdict(self), GENERATOR_FIELDS)
