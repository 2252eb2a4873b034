"""The flight model against MuJoCo's dynamics of the same bodies, and its invariants."""

import math

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from brachx.robot import acrobot, flight, hand, mjcf, servo
from brachx.robot.config import default_robot

pytestmark = pytest.mark.usefixtures("float64_module")  # float64, this module only

ROBOTS = {
    "nominal": default_robot(),
    "long-heavy": default_robot().replace(
        link_length1=0.33, link_length2=0.28, link_mass1=0.52, link_mass2=0.41
    ),
}


def _robot_and_locks(name: str, locks: str):
    cfg = ROBOTS[name]
    q1, q2 = mjcf.start_posture(cfg)
    lk = (
        flight.FlightLocks.at_release(q1, q2)
        if locks == "release"
        else flight.FlightLocks(0.4, -1.1)
    )
    m = flight.build_flight_model(cfg, lk)
    return m, flight.flight_params(m)


@pytest.mark.parametrize("name", sorted(ROBOTS))
@pytest.mark.parametrize("locks", ["release", "other"])
def test_mass_matrix_and_bias_match_mujoco(name, locks):
    m, p = _robot_and_locks(name, locks)
    assert m.nq == 4 and m.nu == 1
    assert [m.joint(i).name for i in range(m.njnt)] == list(flight.FLIGHT_JOINTS)
    d = mujoco.MjData(m)
    rng = np.random.default_rng(3)
    # the closed forms as compiled programs (the parameters are arguments: one program for
    # every robot), not op by op
    mass, bias_of, hand = map(
        jax.jit, (flight.mass_matrix, flight.bias_force, flight.hand_b_position)
    )
    for _ in range(8):
        s = np.r_[rng.uniform(-1, 1, 2), rng.uniform(-3, 3, 2)]
        ds = rng.uniform(-4, 4, 4)
        d.qpos[:] = flight.to_qpos(m, s)
        d.qvel[:] = ds
        mujoco.mj_forward(m, d)
        full = np.zeros((4, 4))
        mujoco.mj_fullM(m, full, d.qM)
        np.testing.assert_allclose(mass(p, jnp.asarray(s)), full, atol=1e-12)
        bias = bias_of(p, jnp.asarray(s), jnp.asarray(ds))
        np.testing.assert_allclose(bias, d.qfrc_bias, atol=1e-11)
        grasp = d.site("grasp_b").xpos[[0, 2]]
        np.testing.assert_allclose(hand(p, jnp.asarray(s)), grasp, atol=1e-12)


@pytest.mark.parametrize("name", sorted(ROBOTS))
def test_closed_form_dynamics_equal_the_autodiff_reference(name):
    _, p = _robot_and_locks(name, "other")
    rng = np.random.default_rng(5)
    y = jnp.asarray(rng.normal(size=(16, 8)) * [1, 1, 2, 2, 2, 2, 6, 6])
    u = jnp.asarray(rng.normal(size=(16, 1)) * 6.0)
    both = jax.jit(
        jax.vmap(
            lambda yy, uu: (
                flight.forward_dynamics(p, yy, uu),
                flight.forward_dynamics_autodiff(p, yy, uu),
            )
        )
    )
    got, ref = both(y, u)
    np.testing.assert_allclose(got, ref, rtol=1e-11, atol=1e-11)


def test_rollout_matches_mujoco_rk4():
    m, p = _robot_and_locks("nominal", "release")
    m.opt.integrator = mujoco.mjtIntegrator.mjINT_RK4
    m.opt.timestep = 1e-3
    d = mujoco.MjData(m)
    s0 = np.array([0.0, 1.6, -0.6, -1.4])
    ds0 = np.array([0.8, 1.5, 2.0, -1.0])
    d.qpos[:] = flight.to_qpos(m, s0)
    d.qvel[:] = ds0
    steps = 600
    u = 0.5 * np.sin(np.arange(steps) * m.opt.timestep * 9.0)[:, None]
    mj = []
    for k in range(steps):
        d.ctrl[0] = u[k, 0]
        mujoco.mj_step(m, d)
        mj.append(np.r_[d.qpos, d.qvel])
    ys = flight.rollout(p, jnp.asarray(np.r_[s0, ds0]), jnp.asarray(u), m.opt.timestep)
    shift = np.r_[s0 - flight.to_qpos(m, s0), np.zeros(4)]
    np.testing.assert_allclose(np.asarray(ys[1:]), np.array(mj) + shift, atol=1e-6)
    assert float(ys[-1, 1]) < 1.6 - 0.5  # it fell: the rollout is not at rest
    # The elbow stayed clear of its joint limit, which the flight model does not have.
    assert float(jnp.max(jnp.abs(ys[:, 3]))) < m.jnt_range[m.joint("elbow").id, 1] - 0.1


def test_centre_of_mass_is_ballistic_and_angular_momentum_is_kept():
    _, p = _robot_and_locks("long-heavy", "other")
    y0 = jnp.array([0.1, 1.6, 0.5, 1.2, 0.6, 1.1, -2.5, 4.0])
    dt, steps = 5e-4, 1600
    u = 6.0 * jnp.sin(jnp.arange(steps) * dt * 13.0)[:, None]  # a hard-working elbow
    ys = flight.rollout(p, y0, u, dt)
    t = jnp.arange(steps + 1) * dt
    c0, v0 = flight.center_of_mass(p, y0)
    com = jax.vmap(lambda y: flight.center_of_mass(p, y)[0])(ys)
    expect = c0 + v0 * t[:, None] - 0.5 * jnp.array([0.0, float(p.gravity)]) * t[:, None] ** 2
    np.testing.assert_allclose(com, expect, atol=1e-6)  # RK4 error, O(dt^4)
    h = jax.vmap(lambda y: flight.angular_momentum(p, y))(ys)
    np.testing.assert_allclose(h, h[0], atol=1e-6)
    assert float(jnp.ptp(ys[:, 3])) > 1.0  # the elbow did move a lot
    # Positive spin is the hinges' sense: a body turning with dtheta > 0 alone has h > 0.
    y_spin = jnp.zeros(8).at[6].set(1.0)
    assert float(flight.angular_momentum(p, y_spin)) > 0


def test_release_state_continues_the_swing():
    """At the release the flight state has the swing's joint rates and hand velocity."""
    _, p = _robot_and_locks("nominal", "release")
    x = jnp.array([0.4, 0.9, 2.5, -1.0])
    pivot = jnp.array([0.424, 1.6])
    y = flight.from_swing(x, pivot)
    np.testing.assert_allclose(y[:2], pivot)
    np.testing.assert_allclose(y[4:6], 0.0)
    v_swing = jax.jvp(lambda q: acrobot.hand_position(p, q), (x[:2],), (x[2:],))[1]
    np.testing.assert_allclose(flight.hand_b_velocity(p, y), v_swing, atol=1e-12)
    np.testing.assert_allclose(
        flight.hand_b_position(p, y[:4]), pivot + acrobot.hand_position(p, x[:2]), atol=1e-12
    )


@pytest.mark.parametrize("field", ["wrist_a", "wrist_b"])
@pytest.mark.parametrize("value", [math.nan, math.inf])
def test_non_finite_locks_are_refused(field, value):
    locks = flight.FlightLocks(0.1, 0.2)._replace(**{field: value})
    with pytest.raises(ValueError, match=f"{field} = "):
        flight.build_flight_model(default_robot(), locks)


@pytest.mark.parametrize("tilt", [0.0, 0.9])
def test_full_model_with_servoed_wrists_follows_the_flight_model(tilt):
    """The 38-DOF model in MuJoCo C, contacts off, wrists servoed at the locks and fingers
    held open, flies as the flight model does (measured: hand B 3.9 mm, theta 0.39 deg
    apart after 0.3 s, 0.46 m of fall), also with hand A released rolled by ``tilt`` on
    its bar (as after swings on a bar caught in flight)."""
    cfg = default_robot()
    x_rel = np.array([0.5, 1.1, 3.0, 1.0])  # a forward release, mid-swing
    locks = flight.FlightLocks.at_release(x_rel[0], x_rel[1], tilt)
    assert locks.wrist_a == pytest.approx(x_rel[0] - tilt)
    p = flight.params_for(cfg, locks)
    spec = mujoco.MjSpec.from_string(mjcf.mjcf_xml(cfg))
    spec.option.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONTACT
    m = spec.compile()
    d = mujoco.MjData(m)
    qa = lambda n: mjcf.joint_qpos_index(m, n)  # noqa: E731
    va = lambda n: mjcf.joint_dof_index(m, n)  # noqa: E731
    d.qpos[qa("wrist_a")], d.qpos[qa("wrist_b")] = locks
    d.qpos[qa("elbow")] = x_rel[1]
    d.qpos[qa("root_rot")] = x_rel[0] - locks.wrist_a  # hand A at tilt: theta = q1
    d.qvel[va("root_rot")], d.qvel[va("elbow")] = x_rel[2], x_rel[3]
    mujoco.mj_forward(m, d)
    y0 = flight.from_swing(jnp.asarray(x_rel), jnp.asarray(d.site("grasp_a").xpos[[0, 2]]))
    acts = {m.actuator(i).name: i for i in range(m.nu)}
    fingers = [n for pre in mjcf.HANDS for n in hand.finger_joint_names(pre) if n in acts]
    steps, dt = 150, m.opt.timestep
    u = np.sin(np.arange(steps) * dt * 8.0)
    for k in range(steps):
        d.ctrl[:] = 0.0
        d.ctrl[acts["elbow"]] = u[k]
        for w, target in zip(("wrist_a", "wrist_b"), locks, strict=True):
            d.ctrl[acts[w]] = servo.pd_law(
                servo.WRIST_KP,
                servo.WRIST_KD,
                target,
                d.qpos[qa(w)],
                0.0,
                d.qvel[va(w)],
                servo.WRIST_LIMIT,
            )
        for f in fingers:
            d.ctrl[acts[f]] = servo.pd_law(2.0, 0.05, 0.0, d.qpos[qa(f)], 0.0, d.qvel[va(f)], 1.2)
        mujoco.mj_step(m, d)
    y = flight.rollout(p, y0, jnp.asarray(u[:, None]), dt)[-1]
    assert float(y0[1] - y[1]) > 0.4  # a real flight: it fell 0.46 m
    theta = d.qpos[qa("root_rot")] + d.qpos[qa("wrist_a")]
    assert abs(float(theta - y[2])) < math.radians(1.0)
    assert abs(float(d.qpos[qa("elbow")] - y[3])) < math.radians(1.0)
    hand_b = np.asarray(flight.hand_b_position(p, y[:4]))
    assert np.linalg.norm(d.site("grasp_b").xpos[[0, 2]] - hand_b) < 0.01
