"""The perturbed expert dataset (paper Sec. 4): sample robots, solve, track, store.

Pipeline of :func:`build_dataset`:

1. :func:`brachx.robot.perturb.sample_perturbations` draws K perturbations, uniform and
   seeded, over the paper's ranges by default (link masses x U(0.8, 1.2), lengths
   + U(-3, 3) cm, initial (q1, q2) + U(-10, 10) deg; :data:`brachx.robot.perturb.PAPER_RANGES`).
2. Each perturbed MJCF is rebuilt and compiled into its swing model;
   the simplified-model parameters are read from it (one source of truth).
3. All K NLPs (:mod:`brachx.trajopt`) are solved by ``jit(vmap(solve))`` in chunks of
   ``solve_chunk`` (one chunk when K <= solve_chunk; the last chunk padded to the same size,
   so one compiled program serves all), then the failures are retried over the whole set.
   With a :class:`~brachx.utils.resume.UnitStore` every solved chunk is kept, and a killed
   job resumes from its last chunk with the same results (each problem's solve does not
   depend on the others in its chunk).
4. Each solution is executed with the PD law of Eq. (7) (:mod:`brachx.control.pd`) in
   the MJX swing model of *that* robot: the K models differ only in a few
   arrays (masses, inertias, positions), which :func:`brachx.robot.batch.batched_mjx_model`
   stacks, so one ``vmap`` over an ``in_axes`` pytree runs all K rollouts in
   one ``lax.scan``.  :func:`brachx.robot.batch.check_batched_model` verifies that every slice
   equals ``mjx.put_model`` of the robot's own compiled model.
Targets (``ExpertSettings.targets``): ``"row"`` swings every robot to the next bar of its row
(the paper's); ``"course"`` gives expert k a single swing of a course drawn over the gap and
height-step ranges (:func:`brachx.robot.course.draw_swings`): a share ``first_fraction``
from the perturbed start posture, the rest from where the catch of a drawn previous gap
left the robot, each to its own bar (``bar_offset``), the experts of a policy conditioned on
the next bar.

5. Everything goes into one ``.npz`` (schema: :data:`SCHEMA`, loader
   :func:`load_experts`).  A problem that did not converge keeps its
   perturbation, objective and violation, but its trajectory arrays are NaN
   and :func:`load_experts` drops it unless asked not to.
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from mujoco import mjx

from brachx import trajopt
from brachx.control import pd, plans
from brachx.robot import course, servo, swing_model
from brachx.robot.batch import batched_mjx_model
from brachx.robot.config import RobotConfig, default_robot
from brachx.robot.perturb import (
    PAPER_RANGES,
    Ranges,
    perturbed_robot,
    sample_perturbations,
    start_angles,
)
from brachx.robot.sim import make_data, mjx_rollout
from brachx.utils.files import atomic_path
from brachx.utils.paths import DATA_DIR
from brachx.utils.progress import Progress
from brachx.utils.resume import UnitStore

SHIPPED_EXPERTS = DATA_DIR / "experts.npz"  # 1024 experts (the experts job, K = 1024)

# File schema of experts.npz: name -> (shape, unit, meaning).  K trajectories,
# S simulation steps, N collocation nodes.
SCHEMA: dict[str, tuple[str, str, str]] = {
    "states": (
        "(K, S+1, 5)",
        "s, rad, rad, rad/s, rad/s",
        "[t, q1, q2, dq1, dq2] of the MJX swing model under PD tracking; row 0 is t = 0",
    ),
    "torques": ("(K, S, 1)", "N m", "elbow torque applied from states[:, i, 0] to the next row"),
    "converged": ("(K,)", "bool", "the NLP converged; rows with False are NaN in states etc."),
    "objective": ("(K,)", "N^2 m^2 s", "J of Eq. (4) at the returned point"),
    "max_defect": ("(K,)", "rad, rad/s", "max |defect| at the returned point"),
    "max_bound_violation": ("(K,)", "N m", "max torque-bound violation"),
    "iterations": ("(K,)", "-", "solver iterations"),
    "solve_stage": (
        "(K,)",
        "-",
        "attempt that converged: 0 first, 1 straight-line retry, 2 neighbour retry, -1 none",
    ),
    "mass_scale": ("(K, 2)", "-", "link_mass1/2 = nominal * mass_scale"),
    "length_offset": ("(K, 2)", "m", "link_length1/2 = nominal + length_offset"),
    "angle_offset": ("(K, 2)", "rad", "initial (q1, q2) = start posture + angle_offset"),
    "link_mass": ("(K, 2)", "kg", "RobotConfig.link_mass1/2 of each robot"),
    "link_length": ("(K, 2)", "m", "RobotConfig.link_length1/2 of each robot"),
    "x0": ("(K, 4)", "rad, rad/s", "initial state of the NLP and the rollout"),
    "xF": ("(K, 4)", "rad, rad/s", "terminal state of the NLP"),
    "t_opt": ("(N,)", "s", "collocation node times"),
    "x_opt": ("(K, N, 4)", "rad, rad/s", "optimal states x* at the nodes"),
    "u_opt": ("(K, N, 1)", "N m", "optimal torques u* at the nodes"),
    "bar_offset": ("(K, 2)", "m", "offset (dx, dz) of the target bar from the holding bar"),
    "hand_error": ("(K,)", "m", "distance of hand B from the target bar axis at t = T (x-z)"),
    "tracking_rms": ("(K,)", "rad", "RMS of q - q_des over the rollout (both joints)"),
    "config_json": ("()", "-", "the resolved experiment config (JSON)"),
}


TARGETS = ("row", "course")  # ExpertSettings.targets

# Stored in float32 by save_experts (float32 MJX rollouts; the bulk of the file).
FLOAT32_FIELDS = ("states", "torques")


@dataclasses.dataclass(frozen=True)
class ExpertSettings:
    """Settings of the ``experts`` job; ``configs/experts.py`` is built from these defaults."""

    num_experts: int = 70  # K perturbed robots and starts (paper: 70) [-]
    seed: int = 0  # PRNG seed of the perturbations [-]
    mass_range: float = PAPER_RANGES.mass  # link masses x U(1 - r, 1 + r) [-]
    length_range: float = PAPER_RANGES.length  # link lengths + U(-r, r) [m]
    angle_range_deg: float = PAPER_RANGES.angle_deg  # initial (q1, q2) + U(-r, r) [deg]
    horizon: float = trajopt.DEFAULT_HORIZON  # T [s]
    num_nodes: int = trajopt.DEFAULT_NUM_NODES  # N [-]
    torque_limit: float = 0.0  # NLP bound [N m]; 0 = RobotConfig.elbow_torque_limit
    kp: float = 60.0  # Eq. (7) proportional gain [N m / rad]
    kd: float = 3.0  # Eq. (7) derivative gain [N m s / rad]
    max_iterations: int = 400  # solver iterations (the approach wedge needs ~180) [-]
    warm_start: bool = True  # start every perturbed NLP from the nominal robot's solution
    retry: bool = True  # re-solve failures from the line, then from the nearest solved problem
    solve_chunk: int = 256  # problems per batched solve (one resumable unit of the job) [-]
    # the swing model's swinging hand: "servo" (on its servoed wrist, as in the full model),
    # "upright" (a point mass at the wrist) or "rigid"
    hand_b: str = swing_model.DEFAULT_HAND_B
    # "row": every swing to the robot's next bar of its row; "course": single swings of
    # courses drawn over the ranges below (brachx.robot.course.draw_swings, seed ``seed``)
    targets: str = "row"
    gap_min: float = course.CourseSpec.gap_min  # horizontal distance to the target bar [m]
    gap_max: float = course.CourseSpec.gap_max  # [m]
    step_min: float = course.CourseSpec.step_min  # height of the target bar above the holding [m]
    step_max: float = course.CourseSpec.step_max  # [m]
    first_fraction: float = course.FIRST_FRACTION  # share of courses' first swings [-]

    @property
    def ranges(self) -> Ranges:
        """The perturbation ranges."""
        return Ranges(self.mass_range, self.length_range, self.angle_range_deg)

    @property
    def course_spec(self) -> course.CourseSpec:
        """The gap and height-step ranges of ``"course"`` targets."""
        return course.CourseSpec(1, self.gap_min, self.gap_max, self.step_min, self.step_max)


def swing_targets(
    settings: ExpertSettings, cfgs: list[RobotConfig], pert, base: RobotConfig
) -> tuple[np.ndarray, np.ndarray]:
    """(starts (K, 2) [rad], bar offsets (K, 2) [m]) of the experts' swings
    (``settings.targets``): the perturbed start posture and the row's next bar, or single
    swings of drawn courses."""
    first = np.array([start_angles(c, pert.angle_offset[i]) for i, c in enumerate(cfgs)])
    if settings.targets == "row":
        return first, np.tile([base.spacing, 0.0], (len(cfgs), 1))
    if settings.targets != "course":
        raise trajopt.TrajoptInputError(f"targets = {settings.targets!r}: one of {TARGETS}")
    lengths = np.array([[c.link_length1, c.link_length2] for c in cfgs])
    drawn = course.draw_swings(
        settings.course_spec, lengths, first, settings.seed, settings.first_fraction, base
    )
    return drawn.start, drawn.bar


def track(
    mx: mjx.Model,
    ref: pd.Reference,
    gains: pd.PDGains,
    limit: jax.Array,
    x0: jax.Array,
    n_steps: int,
    hand_site: int,
    target_xz: jax.Array,
) -> dict[str, jax.Array]:
    """PD rollout of one robot (pure; vmap it): states (S+1, 5), torques (S, 1), errors."""
    # poses only: the rollout's first mjx.step computes the rest (the same to the bit)
    d0 = make_data(mx, *servo.full_state(mx.nq, x0[:2], x0[2:]), kinematics_only=True)

    def policy(m, d):
        tau = pd.elbow_command(ref, gains, limit, d.time, d.qpos[:2], d.qvel[:2])
        return servo.controls(d.qpos, d.qvel, tau, d.time)

    def record(m, d):
        x_des, _ = pd.reference_at(ref, d.time)
        return {
            "state": jnp.concatenate([d.time[None], d.qpos[:2], d.qvel[:2]]),
            "ctrl": d.ctrl[:1],
            "err": d.qpos[:2] - x_des[:2],
        }

    d_end, rec = mjx_rollout(mx, d0, n_steps, policy, record)
    first = jnp.concatenate([d0.time[None], d0.qpos[:2], d0.qvel[:2]])
    hand = d_end.site_xpos[hand_site]
    return {
        "states": jnp.concatenate([first[None], rec["state"]]),
        "torques": rec["ctrl"],
        "hand_error": jnp.hypot(hand[0] - target_xz[0], hand[2] - target_xz[1]),
        "tracking_rms": jnp.sqrt(jnp.mean(rec["err"] ** 2)),
    }


def _solve_chunks(
    solver, problems, guess, k: int, size: int, store: UnitStore | None, progress: Progress | None
):
    """``solver`` over the k problems in chunks of ``size`` (stored and reused via ``store``);
    the solutions of all k."""
    starts = list(range(0, k, size))
    pick = lambda s: np.minimum(np.arange(s, s + size), k - 1)  # noqa: E731 - pads the last
    part = jax.tree.map(lambda a: a[pick(0)], problems)
    abstract = jax.eval_shape(solver, part, *guess)
    leaves_def = jax.tree.structure(abstract)
    parts = []
    for i, s in enumerate(starts):
        stored = store.get_arrays(f"solve_{i}") if store is not None else None
        if stored is None:
            part = jax.tree.map(lambda a, s=s: a[pick(s)], problems)
            sol = jax.block_until_ready(solver(part, *guess))
            leaves = [np.asarray(v) for v in jax.tree.leaves(sol)]
            if store is not None:
                store.put_arrays(f"solve_{i}", {f"leaf_{j}": v for j, v in enumerate(leaves)})
            if progress is not None:
                progress.update(f"problems {s}-{min(s + size, k) - 1}")
        else:
            leaves = [stored[f"leaf_{j}"] for j in range(len(stored))]
        parts.append(leaves)
    cat = [np.concatenate(ls)[:k] for ls in zip(*parts, strict=True)]
    return jax.tree.unflatten(leaves_def, [jnp.asarray(v) for v in cat])


def build_dataset(
    settings: ExpertSettings,
    base: RobotConfig | None = None,
    store: UnitStore | None = None,
    progress: bool | None = None,
) -> dict[str, Any]:
    """Run the whole pipeline; returns the arrays of :data:`SCHEMA` and stage timings [s].

    ``store``: solved chunks are kept there and read back (resume); ``progress``: a bar over
    the chunks (None: on a terminal; otherwise a line per chunk; False: silent)."""
    trajopt.enable_float64()
    base = base or default_robot()
    k = settings.num_experts
    trajopt.check_request(settings.num_nodes, settings.horizon, -1.0, 1.0)
    if k < 1:
        raise trajopt.TrajoptInputError(f"num_experts = {k} must be >= 1")
    timings: dict[str, float] = {}

    t0 = time.perf_counter()
    pert = sample_perturbations(jax.random.key(settings.seed), k, settings.ranges)
    cfgs = [perturbed_robot(base, pert, i) for i in range(k)]
    swing_model.check_hand_b(settings.hand_b)
    models = [swing_model.build_swing_model(c, settings.hand_b) for c in cfgs]
    limit = settings.torque_limit or base.elbow_torque_limit
    starts, bars = swing_targets(settings, cfgs, pert, base)
    row = settings.targets == "row"
    problems = []
    for c, m, q0, (dx, dz) in zip(cfgs, models, starts, bars, strict=True):
        qf = None if row else course.reach_posture(c.link_length1, c.link_length2, dx, dz)
        folds = not row and plans.folds(c.link_length1, c.link_length2, tuple(q0), qf)
        problems.append(
            trajopt.swing_problem(
                c, q0, settings.horizon, limit, hand_b=settings.hand_b,
                params=swing_model.acrobot_params(m), qf=qf,
                departure=trajopt.departure_side(settings.hand_b) if folds else None,
            )
        )  # fmt: skip
    problems = trajopt.stack_problems(problems)
    timings["build models"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    options = trajopt.SolverOptions(
        num_nodes=settings.num_nodes, max_iterations=settings.max_iterations
    )
    guess = None
    if settings.warm_start:
        nominal = trajopt.swing_problem(
            base, None, settings.horizon, settings.torque_limit or None, hand_b=settings.hand_b
        )
        nominal_sol = trajopt.single_solver(options)(nominal)
        if not bool(nominal_sol.converged):
            raise trajopt.TrajoptInputError(
                f"the nominal problem did not converge, so it cannot warm-start the batch:"
                f" {trajopt.report(nominal_sol)}"
            )
        guess = (nominal_sol.x, nominal_sol.u)
    solver = (
        trajopt.batch_solver_warm(options) if guess is not None else trajopt.batch_solver(options)
    )
    size = min(int(settings.solve_chunk), k)
    n_chunks = -(-k // size)
    done = sum(store.get_arrays(f"solve_{i}") is not None for i in range(n_chunks)) if store else 0
    with Progress(n_chunks, "chunk", "experts: solve", initial=done, enabled=progress) as bar:
        sol = _solve_chunks(solver, problems, guess or (), k, size, store, bar)
    if settings.retry:
        # course swings to short gaps: the retries without the approach wedge's slope, as the
        # course plans (brachx.control.plans.relaxed)
        sol, stage = trajopt.retry_failures(
            problems if row else plans.relaxed(problems), sol, options,
            retry_line=guess is not None, first_size=size,
        )  # fmt: skip
    else:
        stage = np.where(np.asarray(sol.converged), 0, -1)
    sol = jax.block_until_ready(sol)
    timings["solve (compile + run)"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    mx, in_axes = batched_mjx_model(models)
    dx = jax.vmap(trajopt.node_derivative)(problems, sol)
    ref = pd.Reference(t=sol.t[0], x=sol.x, dx=dx, u=sol.u)
    gains = pd.PDGains(kp=jnp.asarray(settings.kp), kd=jnp.asarray(settings.kd))
    n_steps = int(round(settings.horizon / models[0].opt.timestep))
    hand_site = models[0].site("grasp_b").id
    target_xz = jnp.asarray(bars + [0.0, base.bar_height])  # (K, 2)
    rollout = jax.jit(
        jax.vmap(
            lambda m, r, x0, bar: track(m, r, gains, limit, x0, n_steps, hand_site, bar),
            in_axes=(in_axes, pd.Reference(None, 0, 0, 0), 0, 0),
        )
    )
    out = jax.block_until_ready(rollout(mx, ref, problems.x0, target_xz))
    timings["track in MJX (compile + run)"] = time.perf_counter() - t0

    conv = np.asarray(sol.converged)
    nan_rows = lambda a: np.where(conv.reshape((-1,) + (1,) * (a.ndim - 1)), a, np.nan)  # noqa: E731
    return {
        "states": nan_rows(np.asarray(out["states"], np.float64)),
        "torques": nan_rows(np.asarray(out["torques"], np.float64)),
        "converged": conv,
        "objective": np.asarray(sol.objective),
        "max_defect": np.asarray(sol.max_defect),
        "max_bound_violation": np.asarray(sol.max_bound_violation),
        "iterations": np.asarray(sol.iterations),
        "solve_stage": stage,
        "mass_scale": pert.mass_scale,
        "length_offset": pert.length_offset,
        "angle_offset": pert.angle_offset,
        "link_mass": np.array([[c.link_mass1, c.link_mass2] for c in cfgs]),
        "link_length": np.array([[c.link_length1, c.link_length2] for c in cfgs]),
        "x0": np.asarray(problems.x0),
        "xF": np.asarray(problems.xf),
        "t_opt": np.asarray(sol.t[0]),
        "x_opt": nan_rows(np.asarray(sol.x)),
        "u_opt": nan_rows(np.asarray(sol.u)),
        "bar_offset": np.asarray(bars, np.float64),
        "hand_error": nan_rows(np.asarray(out["hand_error"], np.float64)),
        "tracking_rms": nan_rows(np.asarray(out["tracking_rms"], np.float64)),
        "timings": timings,
    }


def save_experts(path: str | Path, data: dict[str, Any], config: dict) -> Path:
    """Write :func:`build_dataset` output as one compressed .npz (:data:`SCHEMA`).

    The rollouts (``states``, ``torques``) are stored in float32, which halves the file; they
    come from float32 MJX rollouts anyway.  Everything else keeps its dtype.
    """
    arrays = {k: np.asarray(data[k]) for k in SCHEMA if k != "config_json"}
    for k in FLOAT32_FIELDS:
        arrays[k] = arrays[k].astype(np.float32)
    with atomic_path(path) as tmp:
        np.savez_compressed(tmp, config_json=np.asarray(json.dumps(config)), **arrays)
    return Path(path)


class ExpertData(NamedTuple):
    """Loaded dataset; every array has the K (or kept-K) axis first, see :data:`SCHEMA`."""

    arrays: dict[str, np.ndarray]
    config: dict

    @property
    def states(self) -> np.ndarray:
        """(K, S+1, 5) [t, q1, q2, dq1, dq2]."""
        return self.arrays["states"]

    @property
    def torques(self) -> np.ndarray:
        """(K, S, 1) [N m]."""
        return self.arrays["torques"]


def load_experts(path: str | Path, converged_only: bool = True) -> ExpertData:
    """Read experts.npz; by default only the problems whose NLP converged."""
    with np.load(path) as f:
        arrays = {k: f[k] for k in f.files}
    config = json.loads(str(arrays.pop("config_json")))
    if "bar_offset" not in arrays and "x0" in arrays:  # an older file: row swings
        arrays["bar_offset"] = np.tile([default_robot().spacing, 0.0], (len(arrays["x0"]), 1))
    missing = set(SCHEMA) - set(arrays) - {"config_json"}
    if missing:
        raise ValueError(f"{path}: not an experts file, missing {sorted(missing)}")
    if converged_only:
        keep = arrays["converged"].astype(bool)
        arrays = {k: (v if k == "t_opt" else v[keep]) for k, v in arrays.items()}
    return ExpertData(arrays=arrays, config=config)
