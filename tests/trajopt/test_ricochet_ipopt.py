"""The multi-phase swing-release-flight-catch NLP (CasADi + IPOPT) of ``ricochet_ipopt``."""

from __future__ import annotations

import importlib.util

import jax.numpy as jnp
import numpy as np
import pytest

from brachx.robot import flight
from brachx.trajopt import ipopt, ricochet_ipopt

pytestmark = [
    pytest.mark.usefixtures("float64_module"),
    pytest.mark.skipif(
        importlib.util.find_spec("casadi") is None,
        reason="needs casadi (pip install brachx[bench])",
    ),
]

SMALL = {"n1": 40, "n2": 20, "t1_guesses": (0.6,)}  # one guess, coarse: a quick solve


def test_casadi_flight_dynamics_equal_the_jax_model(cfg):
    for locks in (None, flight.FlightLocks(0.5, -2.0)):
        p = flight.params_for(cfg, locks or ricochet_ipopt.default_locks(cfg))
        f = ricochet_ipopt.flight_dynamics_function()
        rng = np.random.default_rng(0)
        for _ in range(10):
            y = rng.normal(size=8) * [1.0, 1.0, 2.0, 2.0, 2.0, 2.0, 5.0, 5.0]
            u = rng.normal(size=1) * 5.0
            ref = np.asarray(flight.forward_dynamics(p, jnp.asarray(y), jnp.asarray(u)))
            got = np.asarray(f(ipopt.robot_vector(p), y, u)).ravel()
            np.testing.assert_allclose(got, ref, rtol=1e-12, atol=1e-12)


def test_a_small_ricochet_converges_and_its_replay_catches(cfg):
    r = ricochet_ipopt.solve_ricochet(cfg, gap=0.5, v_catch=1.0, **SMALL)
    assert r["success"], r["return_status"]
    assert r["max_violation"] < 1e-8
    assert r["catch_speed"] <= 1.0 + 1e-8
    v = r["catch_velocity"]
    assert v[0] >= -1e-8 and v[1] >= -1e-8  # from the near side and from below
    # the state is continuous at the release: pivot at rest at the bar, theta = q1
    release = np.asarray(flight.from_swing(r["x1"][-1], jnp.zeros(2)))
    np.testing.assert_allclose(r["y2"][0], release, atol=1e-9)
    lo, hi = -cfg.elbow_torque_limit - 1e-8, cfg.elbow_torque_limit + 1e-8
    assert lo <= min(r["u1"].min(), r["u2"].min()) and max(r["u1"].max(), r["u2"].max()) <= hi
    pf = flight.params_for(cfg, ricochet_ipopt.default_locks(cfg))
    hand = np.asarray(flight.hand_b_position(pf, jnp.asarray(r["y2"][-1, :4])))
    np.testing.assert_allclose(hand, [0.5, 0.0], atol=1e-8)
    assert r["sim_miss"] < 0.01  # [m]: the open-loop replay of the torques
    assert r["sim_flight_miss"] < 0.005


@pytest.mark.parametrize(
    "case",
    [
        {"gap": 10.0, "t2_bounds": (0.05, 0.3)},  # the centre of mass at 30 m/s
        {"gap": 0.9, "v_catch": 0.0, "t2_bounds": (0.05, 0.06)},
    ],
    ids=["gap-10m-in-0.3s", "still-catch-in-60ms"],
)
def test_an_impossible_ricochet_is_reported_as_failed(cfg, case):
    r = ricochet_ipopt.solve_ricochet(cfg, **SMALL, max_iter=300, simulate_check=False, **case)
    assert not r["success"]
    assert r["return_status"] != "Solve_Succeeded"
    assert r["max_violation"] > 1e-6  # the violation is reported, not hidden
    assert r["converged"] == 0


def test_a_release_box_keeps_the_release_inside_it(cfg):
    """From the back swing's turn after a catch (q1 = -2.1 rad, at rest) the free move swings
    through passively and releases far from the move from the start posture; bounded to a
    box around that move's release, it releases inside the box and pays torque for it."""
    nominal = ricochet_ipopt.plan_flight(cfg, 0.75, iterations=0)
    x0, half = np.array([-2.1, 0.0, 0.0, 0.0]), np.array([0.1, 0.2, 0.5, 1.0])
    box = (nominal["x1"][-1] - half, nominal["x1"][-1] + half)
    free = ricochet_ipopt.plan_flight(cfg, 0.75, x0=x0, start=nominal, iterations=0)
    held = ricochet_ipopt.plan_flight(
        cfg, 0.75, x0=x0, start=nominal, iterations=0, release_box=box
    )
    assert free["success"] and held["success"]
    assert np.any(np.abs(free["x1"][-1] - nominal["x1"][-1]) > half)  # the box is binding
    assert np.all(held["x1"][-1] >= box[0] - 1e-8) and np.all(held["x1"][-1] <= box[1] + 1e-8)
    assert held["objective"] > free["objective"]
    assert held["max_violation"] < 1e-8
