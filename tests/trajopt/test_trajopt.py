"""Trapezoidal collocation NLP and its augmented-Lagrangian solver (float64)."""

from __future__ import annotations

import subprocess
import sys

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from brachx import trajopt
from brachx.control import pd
from brachx.robot import mjcf, perturb, servo, swing_model
from brachx.robot.config import default_robot
from brachx.trajopt import newton

pytestmark = pytest.mark.usefixtures("float64_module")


N = 21
BATCH = 21  # every batched solve in this file uses this shape: one compile
OPTS = trajopt.SolverOptions(num_nodes=N)


def _nominal() -> trajopt.Problem:
    """The paper's problem: the rigid two-link swing model, no release floor or wedge."""
    return trajopt.swing_problem(default_robot(), hand_b="rigid")


def _servo_nominal(release=None, approach=None) -> trajopt.Problem:
    """The servo-model problem (release floor and approach wedge unless given)."""
    return trajopt.swing_problem(
        default_robot(), hand_b="servo", release=release, approach=approach
    )


def _solve(problems: list[trajopt.Problem], options=OPTS) -> trajopt.Solution:
    """Solve up to BATCH problems in one fixed-shape batch (padded with the nominal)."""
    padded = problems + [_nominal()] * (BATCH - len(problems))
    sol = trajopt.batch_solver(options)(trajopt.stack_problems(padded))
    return jax.tree.map(lambda a: a[: len(problems)], sol)


def _perturbed(k: int, seed: int = 1) -> list[trajopt.Problem]:
    pert = perturb.sample_perturbations(jax.random.key(seed), k, perturb.PAPER_RANGES)
    out = []
    for i in range(k):
        cfg = perturb.perturbed_robot(default_robot(), pert, i)
        x0 = trajopt.rest_state(perturb.start_angles(cfg, pert.angle_offset[i]))
        xf = trajopt.rest_state(mjcf.target_posture(cfg))
        params = swing_model.params_for(cfg, hand_b="rigid")
        out.append(trajopt.make_problem(params, x0, xf, trajopt.DEFAULT_HORIZON, 12.0))
    return out


def _random_point(n: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    w = jnp.asarray(rng.normal(size=(n, 5)))
    return w[:, :4], w[:, 4:], rng


def test_objective_trapezoid_weights():
    pr = _nominal()
    n = 7
    x = jnp.zeros((n, 4))
    u = jnp.full((n, 1), 2.0)
    assert float(trajopt.objective(x, u, pr)) == pytest.approx(4.0 * float(pr.horizon), rel=1e-14)
    w = trajopt.trapezoid_weights(n, jnp.float64)
    assert float(w[0]) == float(w[-1]) == 0.5 and float(w.sum()) == n - 1


def test_nlp_gradients_match_finite_differences():
    pr = _nominal()
    n = 5
    x, u, rng = _random_point(n)
    z = jnp.concatenate([x, u], 1).ravel()
    split = lambda z: (z.reshape(n, 5)[:, :4], z.reshape(n, 5)[:, 4:])  # noqa: E731
    funcs = {
        "objective": lambda z: trajopt.objective(*split(z), pr)[None],
        "constraints": lambda z: trajopt.equality_constraints(*split(z), pr),
    }
    h = 1e-6
    for name, f in funcs.items():
        f = jax.jit(f)  # the differences' 2 x 25 evaluations in one program, not op by op
        jac = jax.jacfwd(f)(z)
        fd = np.stack(
            [(f(z.at[i].add(h)) - f(z.at[i].add(-h))) / (2 * h) for i in range(z.size)], 1
        )
        np.testing.assert_allclose(jac, fd, rtol=1e-6, atol=1e-6, err_msg=name)


@pytest.mark.parametrize("n", [1, 2, 3, 4, 6, 9, 41])
def test_cyclic_reduction_solves_block_tridiagonal_systems_of_every_length(n):
    """Odd and even lengths at every level of the reduction (41 -> 21 -> 11 -> 6 -> 3 -> 2
    -> 1 for the paper's N), 5 x 5 blocks as in the swing NLP and 3 x 3 ones: the solve
    equals the dense one, and ``ok`` says exactly whether the shifted matrix is PD."""
    rng = np.random.default_rng(n)
    for b in (5, 3):
        a = rng.normal(size=(n, b, b))
        diag = a @ np.swapaxes(a, 1, 2) + 0.05 * np.eye(b)
        upper = 0.6 * rng.normal(size=(n - 1, b, b))
        rhs = rng.normal(size=(n, b))
        dense = newton.dense_matrix(diag, upper)
        lowest = np.linalg.eigvalsh(dense).min()
        solve = jax.jit(newton.block_tridiag_solve)
        for shift in (-lowest - 0.1, -lowest + 0.1, abs(lowest) + 1.0):
            step, ok = solve(diag, upper, rhs, shift)
            assert bool(ok) == (lowest + shift > 0), (b, shift, lowest)
            if lowest + shift > 0:
                ref = np.linalg.solve(dense + shift * np.eye(n * b), rhs.ravel())
                np.testing.assert_allclose(np.asarray(step).ravel(), ref, rtol=1e-8, atol=1e-9)


@pytest.mark.parametrize("departure", [False, True], ids=["approach", "both wedges"])
def test_structured_gradient_hessian_and_solve_match_dense(departure):
    # Servo robot with the release floor and the approach wedge over most nodes, or the
    # approach wedge over the last three nodes and the departure wedge over the first two.
    pr = _servo_nominal()._replace(u_max=jnp.asarray(0.5), u_min=jnp.asarray(-0.5))
    pr = pr._replace(release_torque=jnp.asarray(0.2), approach_time=jnp.asarray(0.5))
    if departure:
        a = jnp.asarray
        pr = pr._replace(approach_time=a(0.3), departure_time=a(0.3), departure_slope=a(0.5))
    n = 7
    x, u, rng = _random_point(n, seed=3)
    w = jnp.concatenate([x, u], 1)
    lam = jnp.asarray(rng.normal(size=4 * n + 4))
    nu = jnp.abs(jnp.asarray(rng.normal(size=3 * n)))
    rho = 3.0
    la = lambda w: trajopt.augmented_lagrangian(w[:, :4], w[:, 4:], pr, lam, nu, rho)  # noqa: E731

    @jax.jit  # one program: the same operations run eagerly, one by one, took 40 s
    def structured(w):
        f_w = jax.vmap(newton.node_dynamics(pr))(w)
        mu = newton.node_weights(lam + rho * newton.constraints_from(w, f_w, pr), n)
        f_w, jac, curv = newton.node_derivatives(w, mu, pr)
        a, b = newton.defect_jacobians(jac, pr)
        c = newton.constraints_from(w, f_w, pr)
        g_b = trajopt.inequality_constraints(w[:, :4], w[:, 4:], pr)
        lam_t, nu_t = lam + rho * c, jnp.maximum(0.0, nu + rho * g_b)
        grad = newton.gradient(w, a, b, pr, lam_t, nu_t)
        active = (nu + rho * g_b > 0)[: 2 * n].reshape(2, n).sum(0).astype(w.dtype)
        path = newton.path_hessian(w, pr, nu, rho)
        diag, upper = newton.hessian_blocks(a, b, curv, pr, active, rho, path)
        return g_b, grad, diag, upper, jax.grad(la)(w), jax.hessian(la)(w)

    g_b, grad, diag, upper, grad_ref, exact = structured(w)
    on = np.asarray(nu + rho * g_b > 0)
    assert on[2 * n :].any() and not on[2 * n :].all()  # some path terms active, some not
    if departure:
        np.testing.assert_array_equal(
            np.asarray(trajopt.departure_window(pr, n)), [0, 1, 1, 0, 0, 0, 0]
        )
        assert on[2 * n + 1 : 2 * n + 3].any()  # a departure term in the Hessian
    np.testing.assert_allclose(grad, grad_ref, rtol=1e-11, atol=1e-10)
    dense = newton.dense_matrix(diag, upper)
    exact = np.asarray(exact).reshape(5 * n, 5 * n)
    np.testing.assert_allclose(dense, exact, rtol=1e-9, atol=1e-8 * np.abs(exact).max())
    shift = 2.0 * np.abs(np.linalg.eigvalsh(dense)).max()
    rhs = jnp.asarray(rng.normal(size=(n, 5)))
    step, ok = newton.block_tridiag_solve(diag, upper, rhs, shift)
    assert bool(ok)
    ref = np.linalg.solve(dense + shift * np.eye(5 * n), np.asarray(rhs).ravel())
    np.testing.assert_allclose(np.asarray(step).ravel(), ref, rtol=1e-10, atol=1e-12)
    _, ok = newton.block_tridiag_solve(diag, upper, rhs, 0.0)
    assert bool(ok) == bool(np.linalg.eigvalsh(dense).min() > 0)


@pytest.mark.slow
def test_matches_scipy_slsqp_on_default_and_20_perturbed():
    problems = [_nominal()] + _perturbed(20)
    sol = _solve(problems)
    assert bool(sol.converged.all()), np.asarray(sol.converged)
    assert float(sol.max_defect.max()) <= 1e-6
    assert float(sol.max_boundary.max()) <= 1e-6
    assert float(sol.max_bound_violation.max()) <= 1e-9
    for i, pr in enumerate(problems):
        ref = trajopt.solve_reference(pr, N, method="SLSQP")
        assert ref["max_defect"] <= 1e-6, (i, ref["message"])
        j, j_ref = float(sol.objective[i]), ref["objective"]
        assert abs(j - j_ref) <= 5e-3 * abs(j_ref), (i, j, j_ref)


def test_batch_is_per_problem_and_does_not_recompile():
    nominal = _nominal()
    weak = nominal._replace(u_max=jnp.asarray(0.05), u_min=jnp.asarray(-0.05))
    far = nominal._replace(xf=jnp.asarray([np.pi, 0.0, 30.0, 0.0]))
    solver = trajopt.batch_program(OPTS)
    sol = _solve([nominal, weak, far])
    size = solver._cache_size()
    # Other robots, starts and bounds in a batch of the same shape: the same program.
    other = _solve(_perturbed(3, seed=7))
    assert solver._cache_size() == size
    assert bool(other.converged.all())
    assert not np.allclose(np.asarray(other.objective), np.asarray(sol.objective[0]))
    assert bool(sol.converged[0]) and not bool(sol.converged[1]) and not bool(sol.converged[2])
    # A failure is reported with its violation, never as a usable trajectory.
    for i in (1, 2):
        one = jax.tree.map(lambda a, i=i: a[i], sol)
        text = trajopt.report(one)
        assert text.startswith("did not converge")
        viol = max(float(one.max_defect), float(one.max_boundary), float(one.max_bound_violation))
        assert viol > 1e-9
    # The others in the batch are unaffected by the failures.
    alone = _solve([nominal])
    assert float(alone.objective[0]) == pytest.approx(float(sol.objective[0]), rel=1e-12)


def test_solution_file_round_trips_problem_and_arrays(tmp_path):
    """save_solution / load_solution: the problem read back is the one solved (its re-solve
    gives the same J), and the arrays are the solution's, bit for bit."""
    a = jnp.asarray  # a departure wedge, so that its fields travel too
    problem = _perturbed(1, seed=3)[0]
    problem = problem._replace(
        departure_time=a(0.1), departure_margin=a(0.01), departure_slope=a(2.0)
    )
    sol = jax.tree.map(lambda a: a[0], _solve([problem]))
    path = trajopt.save_solution(tmp_path / "one.npz", problem, sol)
    back, data = trajopt.load_solution(path)
    for a, b in zip(jax.tree.leaves(problem), jax.tree.leaves(back), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    for key, field in (("x", "x"), ("u", "u"), ("t", "t"), ("objective", "objective")):
        np.testing.assert_array_equal(data[key], np.asarray(getattr(sol, field)))
    assert int(data["N"]) == N and bool(data["converged"])
    again = jax.tree.map(lambda a: a[0], _solve([back]))
    assert float(again.objective) == float(sol.objective)
    # a file written before the departure wedge has none
    old = {k: v for k, v in data.items() if not k.startswith("departure_")}
    np.savez(tmp_path / "old.npz", **old)
    assert float(trajopt.load_solution(tmp_path / "old.npz")[0].departure_time) == 0.0
    np.savez(tmp_path / "bad.npz", x=np.zeros(3))
    with pytest.raises(ValueError, match="bad.npz is not a swing solution"):
        trajopt.load_solution(tmp_path / "bad.npz")


def test_bad_requests_end_with_a_clear_message():
    for n, t in ((2, 0.8), (21, 0.0), (21, -1.0)):
        with pytest.raises(trajopt.TrajoptInputError, match="did not converge"):
            trajopt.check_request(n, t, -12.0, 12.0)
    with pytest.raises(trajopt.TrajoptInputError, match="did not converge"):
        trajopt.make_problem(_nominal().params, np.zeros(4), np.zeros(4), 0.8, -1.0)
    out = subprocess.run(
        [sys.executable, "-m", "brachx.trajopt", "--N", "2"], capture_output=True, text=True
    )
    assert out.returncode == 1
    assert "did not converge" in out.stderr and "N = 2" in out.stderr
    assert "Traceback" not in out.stderr


def test_cost_sensitivity_matches_finite_differences():
    nominal = _nominal()
    h = 1e-5
    cases = {
        "mass[1]": lambda p, d: p._replace(
            params=p.params._replace(mass=p.params.mass.at[1].add(d))
        ),
        "length1": lambda p, d: p._replace(params=p.params._replace(length1=p.params.length1 + d)),
        "inertia[1]": lambda p, d: p._replace(
            params=p.params._replace(inertia=p.params.inertia.at[1].add(d))
        ),
        "gravity": lambda p, d: p._replace(params=p.params._replace(gravity=p.params.gravity + d)),
        "x0[0]": lambda p, d: p._replace(x0=p.x0.at[0].add(d)),
    }
    problems = [nominal] + [f(nominal, s * h) for f in cases.values() for s in (1, -1)]
    sol = _solve(problems)
    assert bool(sol.converged.all())
    sens = trajopt.cost_sensitivity(nominal, jax.tree.map(lambda a: a[0], sol))
    analytic = {
        "mass[1]": sens.params.mass[1],
        "length1": sens.params.length1,
        "inertia[1]": sens.params.inertia[1],
        "gravity": sens.params.gravity,
        "x0[0]": sens.x0[0],
    }
    for i, name in enumerate(cases):
        fd = (float(sol.objective[1 + 2 * i]) - float(sol.objective[2 + 2 * i])) / (2 * h)
        assert float(analytic[name]) == pytest.approx(fd, rel=2e-3, abs=1e-4), name


def _replay_error(sol: trajopt.Solution, steps_per_node: int = 200) -> float:
    """Open-loop u* (linear in t) on the MuJoCo swing model (RK4, fine step); max |q - q*|."""
    m = swing_model.build_swing_model(default_robot(), hand_b="rigid")
    m.opt.integrator = mujoco.mjtIntegrator.mjINT_RK4
    t, x, u = (np.asarray(a) for a in (sol.t, sol.x, sol.u))
    h = (t[1] - t[0]) / steps_per_node
    m.opt.timestep = h
    d = mujoco.MjData(m)
    d.qpos[:], d.qvel[:] = x[0, :2], x[0, 2:]
    err = 0.0
    for k in range(len(t) - 1):
        for j in range(steps_per_node):
            s = (j + 0.5) / steps_per_node  # torque at the middle of the step
            d.ctrl[0] = u[k, 0] + s * (u[k + 1, 0] - u[k, 0])
            mujoco.mj_step(m, d)
        err = max(err, float(np.abs(d.qpos - x[k + 1, :2]).max()))
    return err


@pytest.mark.slow
def test_open_loop_replay_error_shrinks_with_n():
    errors = {}
    for n in (11, 21, 41):
        if n == N:
            sol = jax.tree.map(lambda a: a[0], _solve([_nominal()]))
        else:
            sol = trajopt.single_solver(trajopt.SolverOptions(num_nodes=n))(_nominal())
        assert bool(sol.converged)
        errors[n] = _replay_error(sol)
    print("open-loop replay max |q - q*| [rad]:", errors)
    assert errors[41] < errors[21] < errors[11]
    assert errors[41] < 0.05


def test_failed_problems_are_retried_and_true_failures_kept():
    """From a useless shared warm start every problem fails; the retries recover the
    default one from the straight line (stage 1) and the T = 0.85 s one, which does not
    converge from the line in 150 iterations, from its converged neighbour (stage 2).
    An infeasible torque bound stays a reported failure (stage -1) with its violation."""
    options = trajopt.SolverOptions(num_nodes=21)
    batch = trajopt.stack_problems(
        [
            trajopt.swing_problem(hand_b="rigid"),
            trajopt.swing_problem(horizon=0.85, hand_b="rigid"),
            trajopt.swing_problem(u_max=0.05, hand_b="rigid"),
        ]
    )
    line = trajopt.batch_solver(options)(batch)
    assert np.asarray(line.converged).tolist() == [True, False, False]
    compiled = trajopt.batch_program(options)._cache_size()
    useless = (jnp.full((21, 4), 3.0), jnp.full((21, 1), 10.0))
    sol, stage = trajopt.solve_batch_with_retries(batch, options, useless, retry_iterations=150)
    assert stage.tolist() == [1, 2, -1]
    # all four attempts (another start, more iterations, a stiffer penalty) ran the program
    # the straight-line batch compiled: the retries are padded to its batch of 3
    assert trajopt.batch_program(options)._cache_size() == compiled
    assert np.asarray(sol.converged).tolist() == [True, True, False]
    assert float(sol.max_defect[0]) <= 1e-9 and float(sol.max_defect[1]) <= 1e-9
    np.testing.assert_allclose(sol.objective[0], line.objective[0], rtol=1e-8)
    assert "did not converge" in trajopt.report(jax.tree.map(lambda a: a[2], sol))
    assert float(sol.max_defect[2]) > 1e-3  # the violation is reported, not hidden


def test_the_stiff_penalty_stage_rescues_what_the_line_does_not_solve():
    """Two servo-model swings of robots perturbed at 1.5x (seed 5, draws 1 and 18) do not
    converge from the straight line in 100 iterations at rho_0 = 1000, and no problem of
    the batch converged to lend its solution: the last stage (rho_0 = STIFF_PENALTY)
    solves both within the same 100 iterations.  (Measured beside it: 1500 iterations from
    the line solve draw 1 to the same J and stop draw 18 in another local optimum, J 1.817
    against the stiff stage's 1.556.)  Draw 1 is in the batch twice, so that the batch has
    the shape of the test above and runs the program it compiled."""
    cfgs, q0, _ = perturb.sample_robots(32, 1.5, 5, default_robot())
    batch = trajopt.stack_problems(
        [trajopt.swing_problem(cfgs[i], q0[i], hand_b="servo") for i in (1, 18, 1)]
    )
    options = trajopt.SolverOptions(num_nodes=21, max_iterations=100)
    line = trajopt.batch_solver(options)(batch)
    assert not np.asarray(line.converged).any()
    compiled = trajopt.batch_program(options)._cache_size()
    sol, stage = trajopt.retry_failures(
        batch, line, options, retry_line=False, retry_iterations=100
    )
    assert stage.tolist() == [3, 3, 3] and bool(np.asarray(sol.converged).all())
    assert trajopt.batch_program(options)._cache_size() == compiled  # no new program
    assert float(np.max(sol.iterations)) <= 100 and float(np.max(sol.max_defect)) <= 1e-6
    assert float(np.max(sol.max_bound_violation)) <= 1e-9
    # the rescued plans replace the failed attempts: these are other trajectories
    assert np.abs(np.asarray(sol.x) - np.asarray(line.x)).max() > 1e-3
    # twice the failures of a first attempt solved in chunks of 3: the retries run in chunks
    # of 3 on the same program, each stage counted as its chunks finish, with the same plans
    twice = jax.tree.map(lambda a: jnp.concatenate([a, a]), (batch, line))
    opened, ticks = [], []
    stages = lambda label, total: opened.append((label, total)) or ticks.append  # noqa: E731
    sol6, stage6 = trajopt.retry_failures(
        *twice, options, retry_line=False, retry_iterations=100, first_size=3, progress=stages
    )
    assert trajopt.batch_program(options)._cache_size() == compiled
    assert stage6.tolist() == [3] * 6 and opened == [("retry, straight line, stiff penalty", 6)]
    assert ticks == [3, 3]
    np.testing.assert_array_equal(np.asarray(sol6.x), np.concatenate([sol.x, sol.x]))


def test_trust_constr_reference_finds_slsqps_optimum():
    """The second scipy method of the reference solver converges on the nominal problem to
    SLSQP's optimum (it handed scipy a list inside a list of constraints, which scipy refuses)."""
    pr = _nominal()
    a = trajopt.solve_reference(pr, N, method="SLSQP")
    b = trajopt.solve_reference(pr, N, method="trust-constr")
    assert a["success"] and b["success"], (a["message"], b["message"])
    assert b["max_defect"] <= 1e-6 and b["max_boundary"] <= 1e-6
    assert abs(b["objective"] - a["objective"]) <= 1e-6 * abs(a["objective"])


def test_release_floor_holds_and_matches_slsqp():
    """The release floor is a per-node lower bound: it binds at the release nodes only,
    costs torque (J rises) and the solution equals SLSQP's with the same bounds."""
    u_r, t_r = trajopt.release_floor("servo")
    assert u_r > 0 and t_r > 0 and trajopt.release_floor("rigid") == (0.0, 0.0)
    off = (0.0, 0.0, 0.0)  # the release floor alone (the wedge has its own test)
    floored, free = _servo_nominal(approach=off), _servo_nominal(release=(0.0, 0.0), approach=off)
    lo = np.asarray(trajopt.lower_bounds(floored, N))
    t = np.asarray(trajopt.node_times(floored.horizon, N))
    np.testing.assert_array_equal(lo, np.where(t <= t_r + 1e-9, u_r, -12.0))
    sol = _solve([floored, free])
    assert bool(sol.converged.all())
    u = np.asarray(sol.u[:, :, 0])
    assert (u[0, t <= t_r + 1e-9] >= u_r - 1e-9).all()
    assert (u[1, :2] < 0).all()  # the unconstrained optimum starts with a negative torque
    assert float(sol.objective[0]) > float(sol.objective[1])
    ref = trajopt.solve_reference(floored, N, method="SLSQP")
    assert ref["max_defect"] <= 1e-6, ref["message"]
    assert abs(float(sol.objective[0]) - ref["objective"]) <= 5e-3 * ref["objective"]
    assert ref["u"][: int((t <= t_r + 1e-9).sum()), 0].min() >= u_r - 1e-6


def test_bad_release_floors_are_refused():
    p = _nominal().params
    for release, word in (
        ((1.0, 0.8), "release time"),
        ((1.0, -0.1), "release time"),
        ((20.0, 0.04), "release torque"),
        ((float("nan"), 0.04), "finite"),
    ):
        with pytest.raises(trajopt.TrajoptInputError, match=word):
            trajopt.make_problem(p, np.zeros(4), np.zeros(4), 0.8, 12.0, release=release)
    with pytest.raises(ValueError, match="hand_b"):
        trajopt.release_floor("claw")


def test_release_floor_keeps_the_released_palm_off_its_old_bar():
    """PD tracking (Eq. 7) of the servo plan in the servo swing model with the palm-bar
    contact: without the floor the released hand strikes its old bar, with it never."""
    from brachx.control import brachiation as br

    m = swing_model.build_swing_model(default_robot(), "servo", old_bar_contact=True)
    gains = br.default_gains()
    ctl = jax.jit(servo.controls)
    limit = gains.elbow_limit
    elbow = jax.jit(lambda ref, t, q, dq: pd.elbow_command(ref, gains, limit, t, q, dq))
    impulse = []
    off = (0.0, 0.0, 0.0)
    for problem in (_servo_nominal(approach=off), _servo_nominal(release=(0.0, 0.0), approach=off)):
        sol = trajopt.solve_checked(problem, trajopt.SolverOptions(num_nodes=41))
        assert bool(sol.converged)
        ref = pd.from_solution(problem, sol)
        d = mujoco.MjData(m)
        d.qpos[:] = m.key_qpos[0]
        mujoco.mj_forward(m, d)
        total, f6 = 0.0, np.zeros(6)
        for _ in range(int(0.3 / m.opt.timestep)):
            q, dq = jnp.asarray(d.qpos[:2], jnp.float32), jnp.asarray(d.qvel[:2], jnp.float32)
            u = elbow(ref, jnp.float32(d.time), q, dq)
            d.ctrl[:] = np.asarray(
                ctl(jnp.asarray(d.qpos), jnp.asarray(d.qvel), u, jnp.float32(d.time))
            )
            mujoco.mj_step(m, d)
            for i in range(d.ncon):
                mujoco.mj_contactForce(m, d, i, f6)
                total += f6[0] * m.opt.timestep
        impulse.append(total)
    assert impulse[0] == 0.0, impulse
    assert impulse[1] > 0.1, impulse


def test_approach_wedge_keeps_the_hand_on_the_near_side_and_matches_slsqp():
    """A short-armed robot whose unconstrained plan overshoots its bar by 9 cm and comes
    back: with the wedge its hand stays on the near side, deeper below the bar farther."""
    from brachx.robot import mjcf

    cfgs, q0, _ = perturb.sample_robots(8, 1.0, 0)  # robot 6: links -2.4 / -1.6 cm
    cfg = cfgs[6]
    x0, xf = trajopt.rest_state(tuple(q0[6])), trajopt.rest_state(mjcf.target_posture(cfg))
    params = swing_model.params_for(cfg, hand_b="servo")
    wedge = trajopt.approach_side("servo")
    release = trajopt.release_floor("servo")
    problems = [
        trajopt.make_problem(params, x0, xf, 0.8, 12.0, release=release, approach=wedge),
        trajopt.make_problem(params, x0, xf, 0.8, 12.0, release=release),
    ]
    sol = _solve(problems, trajopt.SolverOptions(num_nodes=N, max_iterations=1000))
    assert bool(sol.converged.all()), trajopt.report(jax.tree.map(lambda a: a[0], sol))
    window = np.asarray(trajopt.approach_window(problems[0], N))
    t = np.asarray(trajopt.node_times(problems[0].horizon, N))
    np.testing.assert_array_equal(window, t >= 0.5 - 1e-9)
    d = [
        np.asarray(trajopt.hand_xz(sol.x[i, :, :2], params) - trajopt.hand_xz(xf[:2], params))
        for i in range(2)
    ]
    t_a, m_a, s_a = wedge
    assert (d[0][window, 0] <= m_a + s_a * d[0][window, 1] + 1e-8).all()
    assert d[1][window, 0].max() > 0.05  # without it the hand passes the bar by > 5 cm
    assert float(sol.max_path_violation[0]) <= 1e-8
    # From the line SLSQP stops in a worse local optimum (J 4.4); started at ours it must
    # stay there if ours satisfies its optimality conditions.
    init = (np.asarray(sol.x[0]) + 1e-3, np.asarray(sol.u[0]) + 1e-2)
    ref = trajopt.solve_reference(problems[0], N, method="SLSQP", init=init)
    assert ref["max_defect"] <= 1e-6 and ref["max_path_violation"] <= 1e-6, ref["message"]
    assert abs(float(sol.objective[0]) - ref["objective"]) <= 5e-3 * ref["objective"]


def test_bad_departure_wedges_are_refused():
    p = _nominal().params
    for departure, word in (
        ((0.6, 0.0, 0.5), "departure time"),  # meets the approach window (0.5 s on)
        ((-0.1, 0.0, 0.5), "departure time"),
        ((0.1, -0.01, 0.5), "margin"),
        ((0.1, 0.0, -1.0), "slope"),
        ((0.1, 0.0), "must be"),
        ((0.1, float("nan"), 0.5), "finite"),
    ):
        with pytest.raises(trajopt.TrajoptInputError, match=word):
            trajopt.make_problem(
                p, np.zeros(4), np.zeros(4), 0.8, 12.0, approach=(0.3, 0.0, 0.2),
                departure=departure,
            )  # fmt: skip


def test_bad_approach_wedges_are_refused():
    p = _nominal().params
    for approach, word in (
        ((0.8, 0.0, 0.2), "approach time"),
        ((0.3, -0.01, 0.2), "margin"),
        ((0.3, 0.0, -1.0), "slope"),
        ((0.3, 0.0), "must be"),
        ((float("inf"), 0.0, 0.2), "finite"),
    ):
        with pytest.raises(trajopt.TrajoptInputError, match=word):
            trajopt.make_problem(p, np.zeros(4), np.zeros(4), 0.8, 12.0, approach=approach)
