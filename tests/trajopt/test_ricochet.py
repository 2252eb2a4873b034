"""The multi-phase ricochetal NLP in JAX (``brachx.trajopt.ricochet`` on ``trajopt.chain``):
its Newton system against autodiff, its optimum against CasADi + IPOPT, failures reported."""

from __future__ import annotations

import importlib.util
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from brachx.robot import flight
from brachx.trajopt import chain, newton, ricochet
from brachx.utils.errors import InputError

pytestmark = pytest.mark.usefixtures("float64_module")

N1, N2 = 40, 20
GUESSES = (0.6,)  # one T1 guess: one compiled program for the module
# From T1 = 0.6 s the solver and IPOPT reach the same optimum at 0.6 m (J = 0.128347); at
# 0.45, 0.5, 0.55, 0.65 and 0.7 m the solver stops in lower local optima than IPOPT's.
GAP = 0.6
HAS_CASADI = importlib.util.find_spec("casadi") is not None


@pytest.fixture(scope="module")
def solved(cfg):
    """A gap of GAP m from the start posture, and 10 m in at most 0.3 s of flight (the
    centre of mass would need 30 m/s), each solved alone: a batch of one from one guess is
    the program that the warm starts below run, so the module compiles one solver."""
    probs = [
        ricochet.make_problem(cfg, gap=GAP),
        ricochet.make_problem(cfg, gap=10.0, t2_bounds=(0.05, 0.3)),
    ]
    sols = [ricochet.solve_ricochet(ricochet.stack([p]), N1, N2, t1_guesses=GUESSES) for p in probs]
    return probs, jax.tree.map(lambda *a: np.concatenate(a), *sols)


def test_newton_system_equals_autodiff_of_the_lagrangian(cfg):
    """The chain's gradient and block-tridiagonal Hessian (curvature weighted by y, the
    inequalities by nu, plus rho J^T J) equal jax.hessian of the assembled Lagrangian."""
    n1, n2 = 6, 4
    ch = ricochet.ricochet_chain(n1, n2)
    p = ricochet.make_problem(cfg, gap=0.7)
    rng = np.random.default_rng(1)
    w = ricochet.initial_nodes(p, 0.6, 0.25, n1, n2)
    w = w + jnp.asarray(rng.normal(size=w.shape)) * 0.05
    w = w.at[:n1, 4:8].set(0.0)
    mc, mg = chain._sizes(ch, p, w)
    c0, g0, _ = jax.jit(lambda w: chain._values(ch, p, w, mc, mg))(w)  # one program, not eager
    y = jnp.asarray(rng.normal(size=c0.shape))
    nu = jnp.asarray(np.abs(rng.normal(size=g0.shape)))
    active = jnp.asarray(rng.integers(0, 2, g0.shape), w.dtype)
    rho = 10.0

    @jax.jit
    def both(w):
        e, phases = chain._evaluate(ch, p, w, mc, mg)
        diag, upper = chain._hessian(ch, p, w, e, phases, y, nu, active, rho, mc, mg)

        def lag(wf):
            cc, gg, obj = chain._values(ch, p, wf.reshape(w.shape), mc, mg)
            return obj + y @ cc + nu @ gg

        def cg(wf):
            return chain._values(ch, p, wf.reshape(w.shape), mc, mg)[:2]

        jc, jg = jax.jacfwd(cg)(w.ravel())
        ref = jax.hessian(lag)(w.ravel()) + rho * jc.T @ jc + rho * jg.T @ (active[:, None] * jg)
        grad_ref = jax.grad(lag)(w.ravel()).reshape(w.shape)
        return diag, upper, ref, chain._gradient(e, y, nu), grad_ref, chain._flat(e), cg(w.ravel())

    diag, upper, ref, grad, grad_ref, (c, g), (c2, g2) = both(w)
    full = newton.dense_matrix(diag, upper)
    np.testing.assert_allclose(full, ref, atol=1e-9 * float(jnp.abs(ref).max()))
    np.testing.assert_allclose(grad, grad_ref, atol=1e-10)
    # the evaluation's c and g are the values' (one layout for both)
    np.testing.assert_allclose(c, c2, atol=1e-14)
    np.testing.assert_allclose(g, g2, atol=1e-14)


def test_a_small_ricochet_converges_and_catches(cfg, solved):
    probs, sol = solved
    assert bool(sol.converged[0]), float(sol.max_violation[0])
    assert sol.max_violation[0] <= 1e-9
    hand = flight.hand_b_position(probs[0].flight, jnp.asarray(sol.y2[0, -1, :4]))
    np.testing.assert_allclose(hand, [GAP, 0.0], atol=1e-9)
    v = sol.catch_velocity[0]
    assert np.hypot(*v) <= ricochet.V_CATCH + 1e-9 and v[0] >= -1e-9 and v[1] >= -1e-9
    release = flight.from_swing(jnp.asarray(sol.x1[0, -1]), jnp.zeros(2))
    np.testing.assert_allclose(sol.y2[0, 0], release, atol=1e-9)
    np.testing.assert_allclose(sol.x1[0, 0], probs[0].x0, atol=1e-9)
    assert ricochet.T1_BOUNDS[0] - 1e-9 <= sol.t1[0] <= ricochet.T1_BOUNDS[1] + 1e-9
    u = np.concatenate([sol.u1[0], sol.u2[0]])
    assert np.abs(u).max() <= cfg.elbow_torque_limit + 1e-9
    q2 = np.concatenate([sol.x1[0, :, 1], sol.y2[0, :, 3]])
    assert np.abs(q2).max() <= math.radians(cfg.elbow_range_deg) + 1e-9


@pytest.mark.skipif(not HAS_CASADI, reason="needs casadi (pip install brachx[bench])")
def test_the_optimum_is_ipopts(cfg, solved):
    from brachx.trajopt import ricochet_ipopt

    _, sol = solved
    r = ricochet_ipopt.solve_ricochet(
        cfg, gap=GAP, n1=N1, n2=N2, t1_guesses=GUESSES, simulate_check=False
    )
    assert r["success"]
    assert abs(float(sol.objective[0]) - r["objective"]) <= 1e-6 * r["objective"]
    assert abs(float(sol.t1[0]) - r["T1"]) < 1e-5 and abs(float(sol.t2[0]) - r["T2"]) < 1e-5
    np.testing.assert_allclose(sol.u1[0], r["u1"], atol=1e-4)
    # IPOPT started from the JAX trajectory stays there: a KKT point of the reference NLP
    start = {"x1": sol.x1[0], "u1": sol.u1[0], "y2": sol.y2[0], "u2": sol.u2[0]}
    start |= {"T1": float(sol.t1[0]), "T2": float(sol.t2[0])}
    again = ricochet_ipopt.solve_ricochet(
        cfg, gap=GAP, n1=N1, n2=N2, start=start, simulate_check=False
    )
    assert again["success"] and again["iterations"] <= 30
    assert abs(again["objective"] - float(sol.objective[0])) <= 1e-6 * again["objective"]


def test_an_impossible_ricochet_is_reported_as_failed(solved):
    _, sol = solved
    assert not bool(sol.converged[1])
    assert int(sol.guesses_converged[1]) == 0
    assert sol.max_violation[1] > 1e-6  # the violation is reported, not hidden
    assert np.isfinite(sol.objective[1])


@settings(max_examples=20, deadline=None)
@given(
    field=st.sampled_from(["gap", "height", "v_catch"]),
    value=st.sampled_from([math.nan, math.inf, -math.inf]),
)
def test_non_finite_requests_are_refused_by_name(cfg, field, value):
    with pytest.raises(InputError, match=f"^{field}="):
        ricochet.make_problem(cfg, **{field: value})


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"gap": -0.1}, "gap"),
        ({"v_catch": -1.0}, "v_catch"),
        ({"t1_bounds": (1.0, 0.5)}, "t1_bounds"),
        ({"t2_bounds": (0.0, 0.5)}, "t2_bounds"),
        ({"t2_bounds": (0.1, math.nan)}, "t2_bounds"),
        ({"x0": np.array([0.0, math.nan, 0.0, 0.0])}, "x0"),
    ],
)
def test_bad_requests_are_refused_by_name(cfg, kwargs, field):
    with pytest.raises(InputError, match=f"^{field}="):
        ricochet.make_problem(cfg, **kwargs)


def test_too_few_nodes_or_no_guess_are_refused():
    with pytest.raises(InputError, match="^n2=2"):
        ricochet.solve_ricochet(None, N1, 2)
    with pytest.raises(InputError, match="^t1_guesses="):
        ricochet.solve_ricochet(None, N1, N2, t1_guesses=())


def test_a_solve_from_its_own_optimum_stays_there(solved):
    """The warm start (``start``) carries every node (not the multipliers): from a converged
    solution the solver ends on the same optimum, in fewer steps than from the guess."""
    probs, sol = solved
    one = ricochet.stack(probs[:1])
    start = jax.tree.map(lambda a: jnp.asarray(a[:1]), sol)
    again = jax.tree.map(np.asarray, ricochet.solve_ricochet(one, N1, N2, start=start))
    assert bool(again.converged[0])
    assert int(again.iterations[0]) < int(sol.iterations[0])
    assert abs(again.objective[0] - sol.objective[0]) <= 1e-6 * sol.objective[0]
    np.testing.assert_allclose(again.y2[0], sol.y2[0], atol=1e-4)


def test_release_locks_reach_their_fixed_point(cfg, solved):
    """plan_flights re-solves with the flight's wrists locked at the planned release; after
    two re-solves one more moves the release posture by under 0.005 rad."""
    _, sol = solved
    start = jax.tree.map(lambda a: jnp.asarray(a[:1]), sol)
    _, fixed = ricochet.plan_flights([cfg], GAP, start=start, iterations=2, n1=N1, n2=N2)
    assert bool(fixed.converged[0])
    _, more = ricochet.plan_flights([cfg], GAP, start=fixed, iterations=0, n1=N1, n2=N2)
    assert bool(more.converged[0])
    lock, lock_more = ricochet.release_locks(fixed)[0], ricochet.release_locks(more)[0]
    assert abs(lock.wrist_a - lock_more.wrist_a) < 5e-3
    assert abs(lock.wrist_b - lock_more.wrist_b) < 5e-3
    # the locks changed the problem: the start posture's locks are not the release's
    assert abs(lock.wrist_a - ricochet.default_locks(cfg).wrist_a) > 0.1


def test_a_start_of_other_sizes_or_robots_is_refused(cfg, solved):
    _, sol = solved
    start = jax.tree.map(lambda a: jnp.asarray(a[:1]), sol)
    with pytest.raises(InputError, match=r"^start has \(n1, n2\)=\(40, 20\)"):
        ricochet.solve_ricochet(None, 30, N2, start=start)
    with pytest.raises(InputError, match="^start has 1 solutions for 2 robots"):
        ricochet.plan_flights([cfg, cfg], GAP, start=start)
    with pytest.raises(InputError, match="^iterations=-1"):
        ricochet.plan_flights([cfg], GAP, iterations=-1)
