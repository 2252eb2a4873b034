"""The perturbed expert dataset (paper Sec. 4): sample robots, solve, track, store.

Pipeline of :func:`build_dataset`:

1. :func:`sample_perturbations` draws K perturbations, uniform and seeded:
   link masses x U(1 - 0.2, 1 + 0.2) (``RobotConfig.link_mass1/2``), link
   lengths + U(-3 cm, +3 cm) (``link_length1/2``), initial joint angles
   + U(-10 deg, +10 deg) on (q1, q2).  The bars stay where the nominal robot
   has them (``bar_spacing`` is fixed to the nominal spacing), so the target
   posture of a perturbed robot is the inverse kinematics that puts its hand on
   the next bar (:func:`brachx.model.target_posture`).
2. Each perturbed MJCF is rebuilt and compiled into its swing model;
   the simplified-model parameters are read from it (one source of truth).
3. All K NLPs (:mod:`brachx.trajopt`) are solved in one ``jit(vmap(solve))``.
4. Each solution is executed with the PD law of Eq. (7) (:mod:`brachx.pd`) in
   the MJX swing model of *that* robot: the K models differ only in a few
   arrays (masses, inertias, positions), which :func:`batched_mjx_model`
   stacks, so one ``vmap`` over an ``in_axes`` pytree runs all K rollouts in
   one ``lax.scan``.  :func:`check_batched_model` verifies that every slice
   equals ``mjx.put_model`` of the robot's own compiled model.
5. Everything goes into one ``.npz`` (schema: :data:`SCHEMA`, loader
   :func:`load_experts`).  A problem that did not converge keeps its
   perturbation, objective and violation, but its trajectory arrays are NaN
   and :func:`load_experts` drops it unless asked not to.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from brachx import model, pd, swing_model, trajopt
from brachx.config import RobotConfig, default_robot
from brachx.sim import make_data, mjx_rollout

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
    "hand_error": ("(K,)", "m", "distance of hand B from the target bar axis at t = T (x-z)"),
    "tracking_rms": ("(K,)", "rad", "RMS of q - q_des over the rollout (both joints)"),
    "config_json": ("()", "-", "the resolved experiment config (JSON)"),
}


# Stored in float32 by save_experts (float32 MJX rollouts; the bulk of the file).
FLOAT32_FIELDS = ("states", "torques")

# Static mjx.Model fields that differ between perturbed robots but do not enter
# mjx.step of the swing model: geom bounding boxes (collision only; the swing
# model disables contacts) and keyframe qpos (not used by stepping).
UNUSED_STATIC_FIELDS = ("geom_aabb", "key_qpos")


class Perturbation(NamedTuple):
    """K sampled perturbations (numpy, float64)."""

    mass_scale: np.ndarray  # (K, 2) [-]
    length_offset: np.ndarray  # (K, 2) [m]
    angle_offset: np.ndarray  # (K, 2) [rad]


@dataclasses.dataclass(frozen=True)
class ExpertSettings:
    """Static settings of the dataset job (mirrors ``configs/experts.py``)."""

    num_experts: int = 70  # K [-]
    seed: int = 0  # PRNG seed [-]
    mass_range: float = 0.2  # relative half-width of the link-mass perturbation [-]
    length_range: float = 0.03  # half-width of the link-length perturbation [m]
    angle_range_deg: float = 10.0  # half-width of the initial-angle perturbation [deg]
    horizon: float = trajopt.DEFAULT_HORIZON  # T [s]
    num_nodes: int = trajopt.DEFAULT_NUM_NODES  # N [-]
    torque_limit: float = 0.0  # NLP bound [N m]; 0 = RobotConfig.elbow_torque_limit
    kp: float = 60.0  # Eq. (7) proportional gain [N m / rad]
    kd: float = 3.0  # Eq. (7) derivative gain [N m s / rad]
    max_iterations: int = 400  # solver iterations (the approach wedge needs ~180) [-]
    warm_start: bool = True  # start every perturbed NLP from the nominal robot's solution
    retry: bool = True  # re-solve failures from the line, then from the nearest solved problem
    hand_b: str = "servo"  # swinging hand in the swing model: "servo", "upright" or "rigid"


def sample_perturbations(key: jax.Array, k: int, s: ExpertSettings) -> Perturbation:
    """K uniform perturbations from ``key`` (split once per quantity)."""
    k_mass, k_len, k_ang = jax.random.split(key, 3)
    u = lambda kk: np.asarray(jax.random.uniform(kk, (k, 2), jnp.float32, -1.0, 1.0), np.float64)  # noqa: E731
    return Perturbation(
        mass_scale=1.0 + s.mass_range * u(k_mass),
        length_offset=s.length_range * u(k_len),
        angle_offset=math.radians(s.angle_range_deg) * u(k_ang),
    )


def perturbed_robot(base: RobotConfig, p: Perturbation, i: int) -> RobotConfig:
    """RobotConfig of perturbation ``i``; the bar row keeps the nominal spacing."""
    return base.replace(
        link_mass1=base.link_mass1 * float(p.mass_scale[i, 0]),
        link_mass2=base.link_mass2 * float(p.mass_scale[i, 1]),
        link_length1=base.link_length1 + float(p.length_offset[i, 0]),
        link_length2=base.link_length2 + float(p.length_offset[i, 1]),
        bar_spacing=base.spacing,
    )


def boundary_states(cfg: RobotConfig, angle_offset: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(x0, xF) (4,) each: perturbed start posture and the IK target, both at rest."""
    q0 = np.asarray(model.start_posture(cfg)) + np.asarray(angle_offset)
    return trajopt.rest_state(q0), trajopt.rest_state(model.target_posture(cfg))


def batched_mjx_model(
    models: list[mujoco.MjModel], always: tuple[str, ...] = ()
) -> tuple[mjx.Model, mjx.Model]:
    """One mjx.Model whose differing arrays carry a leading K axis, and its vmap in_axes.

    Every array field of ``mjx.Model`` that also exists on ``MjModel`` is
    compared across the K models; the traced fields that differ anywhere are
    stacked (axis 0), all others are shared.  Static fields may differ only if
    listed in :data:`UNUSED_STATIC_FIELDS`.  Model sizes must agree.  Fields
    named in ``always`` (``stat.<name>`` for mjStatistic) are stacked even
    where they agree, so batches of different perturbation sizes share one
    ``in_axes`` (and one compiled rollout).
    """
    mx = mjx.put_model(models[0])
    batched: dict[str, jax.Array] = {}
    for f in dataclasses.fields(mx):
        ref = getattr(models[0], f.name, None)
        if not isinstance(ref, np.ndarray):
            continue
        vals = [getattr(m, f.name) for m in models]
        if any(v.shape != ref.shape for v in vals):
            raise ValueError(f"models differ in the shape of {f.name}; cannot batch")
        if f.name not in always and all(np.array_equal(v, ref) for v in vals[1:]):
            continue
        if not isinstance(getattr(mx, f.name), jax.Array):
            # Static (numpy) fields of mjx.Model cannot carry a batch axis.
            if f.name not in UNUSED_STATIC_FIELDS:
                raise ValueError(f"static mjx.Model field {f.name} differs between robots")
            continue
        batched[f.name] = jnp.asarray(np.stack(vals), getattr(mx, f.name).dtype)
    # mjStatistic (mean inertia scales the constraint solver's tolerance) is a
    # nested struct: stack those of its fields that differ, like the arrays above.
    stat_batched = {}
    for f in dataclasses.fields(mx.stat):
        vals = [np.asarray(getattr(m.stat, f.name)) for m in models]
        forced = f"stat.{f.name}" in always
        if forced or not all(np.array_equal(v, vals[0]) for v in vals[1:]):
            stat_batched[f.name] = jnp.asarray(np.stack(vals), getattr(mx.stat, f.name).dtype)
    in_axes = jax.tree.map(lambda _: None, mx).replace(**{k: 0 for k in batched})
    stat_axes = jax.tree.map(lambda _: None, mx.stat).replace(**{k: 0 for k in stat_batched})
    in_axes = in_axes.replace(stat=stat_axes)
    return mx.replace(stat=mx.stat.replace(**stat_batched), **batched), in_axes


def model_slice(mx: mjx.Model, in_axes: mjx.Model, i: int) -> mjx.Model:
    """Robot ``i`` of a :func:`batched_mjx_model`."""
    return jax.tree.map(lambda a, ax: a if ax is None else a[i], mx, in_axes)


def check_batched_model(
    mx: mjx.Model, in_axes: mjx.Model, models: list[mujoco.MjModel], indices: list[int]
) -> float:
    """Largest difference between slices of the batch and ``mjx.put_model`` of each robot.

    Every field is compared except :data:`UNUSED_STATIC_FIELDS`, which cannot
    carry a batch axis and are not read when stepping without contacts.
    """
    worst = 0.0
    for i in indices:
        own = mjx.put_model(models[i])
        mine = model_slice(mx, in_axes, i)
        for f in dataclasses.fields(own):
            if f.name in UNUSED_STATIC_FIELDS:
                continue
            for a, b in zip(
                jax.tree.leaves(getattr(mine, f.name)),
                jax.tree.leaves(getattr(own, f.name)),
                strict=True,
            ):
                a, b = np.asarray(a), np.asarray(b)
                if a.shape != b.shape:
                    return math.inf
                if a.size and np.issubdtype(a.dtype, np.number):
                    worst = max(worst, float(np.max(np.abs(a.astype(float) - b.astype(float)))))
    return worst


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
    d0 = make_data(mx, *swing_model.full_state(mx.nq, x0[:2], x0[2:]))

    def policy(m, d):
        tau = pd.elbow_command(ref, gains, limit, d.time, d.qpos[:2], d.qvel[:2])
        return swing_model.controls(d.qpos, d.qvel, tau, d.time)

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


def build_dataset(settings: ExpertSettings, base: RobotConfig | None = None) -> dict[str, Any]:
    """Run the whole pipeline; returns the arrays of :data:`SCHEMA` and stage timings [s]."""
    trajopt.enable_float64()
    base = base or default_robot()
    k = settings.num_experts
    trajopt.check_request(settings.num_nodes, settings.horizon, -1.0, 1.0)
    if k < 1:
        raise trajopt.TrajoptInputError(f"num_experts = {k} must be >= 1")
    timings: dict[str, float] = {}

    t0 = time.perf_counter()
    pert = sample_perturbations(jax.random.key(settings.seed), k, settings)
    cfgs = [perturbed_robot(base, pert, i) for i in range(k)]
    if settings.hand_b not in swing_model.HAND_B_MODES:
        raise ValueError(f"hand_b = {settings.hand_b!r}: choose one of {swing_model.HAND_B_MODES}")
    models = [swing_model.build_swing_model(c, settings.hand_b) for c in cfgs]
    params = [swing_model.acrobot_params(m) for m in models]
    bounds = [boundary_states(c, pert.angle_offset[i]) for i, c in enumerate(cfgs)]
    limit = settings.torque_limit or base.elbow_torque_limit
    release = swing_model.release_floor(settings.hand_b)
    approach = swing_model.approach_side(settings.hand_b)
    problems = trajopt.stack_problems(
        [
            trajopt.make_problem(
                p, x0, xf, settings.horizon, limit, release=release, approach=approach
            )
            for p, (x0, xf) in zip(params, bounds, strict=True)
        ]
    )
    timings["build models"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    options = trajopt.SolverOptions(
        num_nodes=settings.num_nodes, max_iterations=settings.max_iterations
    )
    guess = None
    if settings.warm_start:
        nominal = trajopt.default_problem(
            base,
            horizon=settings.horizon,
            u_max=settings.torque_limit or None,
            hand_b=settings.hand_b,
        )
        nominal_sol = trajopt.single_solver(options)(nominal)
        if not bool(nominal_sol.converged):
            raise trajopt.TrajoptInputError(
                f"the nominal problem did not converge, so it cannot warm-start the batch:"
                f" {trajopt.report(nominal_sol)}"
            )
        guess = (nominal_sol.x, nominal_sol.u)
    if guess is not None:
        sol = trajopt.batch_solver_warm(options)(problems, *guess)
    else:
        sol = trajopt.batch_solver(options)(problems)
    if settings.retry:
        sol, stage = trajopt.retry_failures(problems, sol, options, retry_line=guess is not None)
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
    target_xz = jnp.asarray([base.spacing, base.bar_height])
    rollout = jax.jit(
        jax.vmap(
            lambda m, r, x0: track(m, r, gains, limit, x0, n_steps, hand_site, target_xz),
            in_axes=(in_axes, pd.Reference(None, 0, 0, 0), 0),
        )
    )
    out = jax.block_until_ready(rollout(mx, ref, problems.x0))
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
        "hand_error": nan_rows(np.asarray(out["hand_error"], np.float64)),
        "tracking_rms": nan_rows(np.asarray(out["tracking_rms"], np.float64)),
        "timings": timings,
    }


def save_experts(path: str | Path, data: dict[str, Any], config: dict) -> Path:
    """Write :func:`build_dataset` output as one compressed .npz (:data:`SCHEMA`).

    The rollouts (``states``, ``torques``) are stored in float32, which halves the file; they
    come from float32 MJX rollouts anyway.  Everything else keeps its dtype.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    arrays = {k: np.asarray(data[k]) for k in SCHEMA if k != "config_json"}
    for k in FLOAT32_FIELDS:
        arrays[k] = arrays[k].astype(np.float32)
    np.savez_compressed(path, config_json=np.asarray(json.dumps(config)), **arrays)
    return path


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
    if "solve_stage" not in arrays:  # files written before the retries existed
        arrays["solve_stage"] = np.where(arrays["converged"].astype(bool), 0, -1)
    missing = set(SCHEMA) - set(arrays) - {"config_json"}
    if missing:
        raise ValueError(f"{path}: not an experts file, missing {sorted(missing)}")
    if converged_only:
        keep = arrays["converged"].astype(bool)
        arrays = {k: (v if k == "t_opt" else v[keep]) for k, v in arrays.items()}
    return ExpertData(arrays=arrays, config=config)


def run(settings: ExpertSettings, workdir: str | Path, config: dict) -> dict[str, Any]:
    """The ``experts`` job: nominal solve (npz), the dataset (npz), printed summary."""
    workdir = Path(workdir)
    trajopt.enable_float64()
    t0 = time.perf_counter()
    base = default_robot()
    nominal = trajopt.default_problem(
        base,
        horizon=settings.horizon,
        u_max=settings.torque_limit or None,
        hand_b=settings.hand_b,
    )
    options = trajopt.SolverOptions(
        num_nodes=settings.num_nodes, max_iterations=settings.max_iterations
    )
    sol = trajopt.solve_checked(nominal, options)
    print(f"nominal: {trajopt.report(sol)}")
    if bool(sol.converged):
        print(f"nominal: wrote {trajopt.save_solution(workdir / 'nominal.npz', nominal, sol)}")
    print(f"stage nominal solve (compile + run): {time.perf_counter() - t0:.1f} s")
    data = build_dataset(settings, base)
    for stage, seconds in data["timings"].items():
        print(f"stage {stage}: {seconds:.1f} s")
    conv = data["converged"]
    print(f"experts: {int(conv.sum())} / {conv.size} converged")
    stage = np.asarray(data["solve_stage"])
    print(
        "experts: converged on "
        + ", ".join(
            f"{name}: {int((stage == i).sum())}" for i, name in enumerate(trajopt.RETRY_STAGES)
        )
    )
    if (~conv).any():
        worst = float(np.max(data["max_defect"][~conv]))
        print(
            f"experts: {int((~conv).sum())} did not converge (max|defect| up to {worst:.2e});"
            " stored as NaN and skipped by load_experts"
        )
    if conv.any():
        he = data["hand_error"][conv]
        print(
            f"experts: PD tracking hand error at T: median {np.median(he) * 100:.2f} cm,"
            f" max {np.max(he) * 100:.2f} cm; within 10 cm: {int((he < 0.10).sum())}"
        )
    path = save_experts(workdir / "experts.npz", data, config)
    print(f"experts: wrote {path}")
    return data
