"""Swing solutions on disk: one ``.npz`` per solution (schema in ``docs/trajopt.md``)."""

from __future__ import annotations

from pathlib import Path

import jax.numpy as jnp
import numpy as np

from brachx.robot.acrobot import AcrobotParams
from brachx.trajopt.problem import PARAM_UNITS, Problem
from brachx.trajopt.solver import Solution
from brachx.utils.files import atomic_path


def save_solution(path: str | Path, problem: Problem, sol: Solution) -> Path:
    """Write one solution as .npz (schema in docs/trajopt.md).

    Keys: t (N,) [s]; x (N, 4) [rad, rad/s]; u (N, 1) [N m]; x0, xF (4,);
    T [s]; N; u_min, u_max [N m]; release_torque [N m], release_time [s];
    approach_time [s], approach_margin [m], approach_slope [-];
    departure_time [s], departure_margin [m], departure_slope [-];
    objective [N^2 m^2 s]; max_defect; max_boundary; max_bound_violation [N m];
    converged; iterations;
    param_<name> for every AcrobotParams field and param_names / param_units
    (SI units, see :data:`PARAM_UNITS`).
    """
    params = {f"param_{k}": np.asarray(v) for k, v in problem.params._asdict().items()}
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        _savez(fh, problem, sol, params)
    return Path(path)


def _savez(fh, problem: Problem, sol: Solution, params: dict) -> None:
    np.savez(
        fh,
        t=np.asarray(sol.t),
        x=np.asarray(sol.x),
        u=np.asarray(sol.u),
        x0=np.asarray(problem.x0),
        xF=np.asarray(problem.xf),
        T=np.asarray(problem.horizon),
        N=np.asarray(sol.t.shape[0]),
        u_min=np.asarray(problem.u_min),
        u_max=np.asarray(problem.u_max),
        release_torque=np.asarray(problem.release_torque),
        release_time=np.asarray(problem.release_time),
        approach_time=np.asarray(problem.approach_time),
        approach_margin=np.asarray(problem.approach_margin),
        approach_slope=np.asarray(problem.approach_slope),
        departure_time=np.asarray(problem.departure_time),
        departure_margin=np.asarray(problem.departure_margin),
        departure_slope=np.asarray(problem.departure_slope),
        objective=np.asarray(sol.objective),
        max_defect=np.asarray(sol.max_defect),
        max_boundary=np.asarray(sol.max_boundary),
        max_bound_violation=np.asarray(sol.max_bound_violation),
        max_path_violation=np.asarray(sol.max_path_violation),
        converged=np.asarray(sol.converged),
        iterations=np.asarray(sol.iterations),
        param_names=np.asarray(list(PARAM_UNITS)),
        param_units=np.asarray([PARAM_UNITS[k] for k in PARAM_UNITS]),
        **params,
    )


def load_solution(path: str | Path) -> tuple[Problem, dict]:
    """Read a :func:`save_solution` file: (Problem, dict of the arrays).  A file without
    the departure keys (written before the departure wedge) has none (t_d = 0)."""
    with np.load(path) as f:
        data = {k: f[k] for k in f.files}
    missing = {f"param_{k}" for k in PARAM_UNITS} - set(data)
    if missing:
        raise ValueError(f"{path} is not a swing solution: missing {sorted(missing)}")
    params = AcrobotParams(**{k: jnp.asarray(data[f"param_{k}"]) for k in PARAM_UNITS})
    problem = Problem(
        params=params,
        x0=jnp.asarray(data["x0"]),
        xf=jnp.asarray(data["xF"]),
        u_min=jnp.asarray(data["u_min"]),
        u_max=jnp.asarray(data["u_max"]),
        horizon=jnp.asarray(data["T"]),
        release_torque=jnp.asarray(data["release_torque"]),
        release_time=jnp.asarray(data["release_time"]),
        approach_time=jnp.asarray(data["approach_time"]),
        approach_margin=jnp.asarray(data["approach_margin"]),
        approach_slope=jnp.asarray(data["approach_slope"]),
        **{
            k: jnp.asarray(data.get(k, np.zeros_like(data["approach_time"])))
            for k in ("departure_time", "departure_margin", "departure_slope")
        },
    )
    return problem, data
