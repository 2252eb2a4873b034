"""The simplified model (paper Eq. 1) against MuJoCo's swing model, in float64."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from jax.experimental import enable_x64

from brachx.robot import acrobot, servo, swing_model
from brachx.robot.config import default_robot

PERTURBED = [
    dict(link_mass1=0.4555 * 1.2, link_mass2=0.4555 * 0.8, link_length1=0.33, link_length2=0.27),
    dict(link_mass1=0.4555 * 0.8, link_mass2=0.4555 * 1.2, link_length1=0.27, link_length2=0.33),
    dict(link_mass1=0.5, link_length2=0.31, elbow_damping=0.05, wrist_damping=0.02),
]


def _states(m: mujoco.MjModel, n: int, seed: int):
    rng = np.random.default_rng(seed)
    lim = m.jnt_range[m.joint("elbow").id, 1]
    for _ in range(n):
        q = np.array([rng.uniform(-np.pi, np.pi), rng.uniform(-0.95 * lim, 0.95 * lim)])
        yield q, rng.uniform(-6, 6, 2), rng.uniform(-12, 12)


def _compare(m: mujoco.MjModel, n: int = 100, seed: int = 0) -> tuple[float, float, float]:
    """Max abs errors of M, bias and qacc over ``n`` random states."""
    p = swing_model.acrobot_params(m)
    d = mujoco.MjData(m)
    mass_fn = jax.jit(acrobot.mass_matrix)
    bias_fn = jax.jit(acrobot.bias_torque)
    fd_fn = jax.jit(acrobot.forward_dynamics)
    em = eb = ea = 0.0
    for q, dq, u in _states(m, n, seed):
        d.qpos[:], d.qvel[:], d.ctrl[:] = q, dq, u
        mujoco.mj_forward(m, d)
        full_m = np.zeros((2, 2))
        mujoco.mj_fullM(m, full_m, d.qM)
        em = max(em, np.abs(full_m - mass_fn(p, jnp.asarray(q))).max())
        eb = max(eb, np.abs(d.qfrc_bias - bias_fn(p, jnp.asarray(q), jnp.asarray(dq))).max())
        x = jnp.concatenate([jnp.asarray(q), jnp.asarray(dq)])
        ea = max(ea, np.abs(d.qacc - fd_fn(p, x, jnp.array([u]))[2:]).max())
    return em, eb, ea


def test_mass_bias_and_qacc_match_mujoco(swing):
    with enable_x64():
        em, eb, ea = _compare(swing)
    assert em < 1e-8 and eb < 1e-8, (em, eb)
    assert ea < 1e-8, ea


@pytest.mark.parametrize("changes", PERTURBED)
def test_perturbed_robot_rebuilt_from_mjcf_matches(changes):
    m = swing_model.build_swing_model(default_robot().replace(**changes), hand_b="rigid")
    with enable_x64():
        p = swing_model.acrobot_params(m)
        em, eb, ea = _compare(m, n=25, seed=1)
    assert np.isclose(float(p.length1), changes.get("link_length1", 0.30))
    assert np.isclose(float(p.length2), changes.get("link_length2", 0.30))
    assert max(em, eb, ea) < 1e-8, (em, eb, ea)


def test_fused_swing_model_equals_unfused_derivation(cfg):
    from brachx.robot import mjcf

    fused = swing_model.build_swing_model(cfg, hand_b="rigid")
    unfused = swing_model.derive_swing_spec(
        mjcf.mjcf_xml(cfg), fuse=False, hand_b="rigid"
    ).compile()
    assert fused.nbody < unfused.nbody
    df, du = mujoco.MjData(fused), mujoco.MjData(unfused)
    for q, dq, u in _states(fused, 30, 2):
        for m, d in ((fused, df), (unfused, du)):
            d.qpos[:], d.qvel[:], d.ctrl[:] = q, dq, u
            mujoco.mj_forward(m, d)
        np.testing.assert_allclose(df.qacc, du.qacc, atol=1e-9)
        np.testing.assert_allclose(df.site("grasp_b").xpos, du.site("grasp_b").xpos, atol=1e-12)


def test_hand_position_matches_mujoco_site(swing):
    with enable_x64():
        p = swing_model.acrobot_params(swing)
        d = mujoco.MjData(swing)
        pivot = None
        for q, _, _ in _states(swing, 20, 3):
            d.qpos[:] = q
            mujoco.mj_kinematics(swing, d)
            pivot = d.joint("wrist_a").xanchor[[0, 2]] if pivot is None else pivot
            got = np.asarray(acrobot.hand_position(p, jnp.asarray(q)))
            np.testing.assert_allclose(got, d.site("grasp_b").xpos[[0, 2]] - pivot, atol=1e-12)


def test_params_vmap_over_perturbed_batch():
    ps = [
        swing_model.params_for(default_robot().replace(**c), dtype=np.float32, hand_b="rigid")
        for c in PERTURBED
    ]
    batch = jax.tree.map(lambda *xs: jnp.stack(xs), *ps)
    x = jnp.array([-0.7, -1.5, 0.1, 0.0])
    u = jnp.array([1.0])
    out = jax.vmap(acrobot.forward_dynamics, in_axes=(0, None, None))(batch, x, u)
    assert out.shape == (len(PERTURBED), 4)
    for i, p in enumerate(ps):  # each row is that robot's own, unbatched dynamics
        np.testing.assert_allclose(out[i], acrobot.forward_dynamics(p, x, u), rtol=1e-5, atol=1e-5)
    assert not np.allclose(out[0], out[1])


def test_energy_is_conserved_without_damping_or_torque(swing):
    """Integrating the model with a fine RK4 keeps kinetic + potential energy constant."""
    with enable_x64():
        p = swing_model.acrobot_params(swing)._replace(damping=jnp.zeros(2))

        def rk4(x, _):
            h, u = 1e-4, jnp.zeros(1)
            k1 = acrobot.forward_dynamics(p, x, u)
            k2 = acrobot.forward_dynamics(p, x + h / 2 * k1, u)
            k3 = acrobot.forward_dynamics(p, x + h / 2 * k2, u)
            k4 = acrobot.forward_dynamics(p, x + h * k3, u)
            return x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4), None

        x0 = jnp.array([-0.8, -1.2, 0.0, 0.5])
        x1, _ = jax.lax.scan(rk4, x0, None, length=5000)
        e0, e1 = acrobot.total_energy(p, x0), acrobot.total_energy(p, x1)
    assert abs(float(e1 - e0)) < 1e-8 * max(1.0, abs(float(e0)))


def test_upright_swinging_hand_is_a_point_mass_at_the_wrist(cfg):
    """hand_b='upright': link 2 carries the whole hand as a point mass at its grasp point."""
    from brachx.robot import hand, swing_model

    rigid = swing_model.acrobot_params(swing_model.build_swing_model(cfg, hand_b="rigid"))
    up = swing_model.acrobot_params(swing_model.build_swing_model(cfg, hand_b="upright"))
    m_link, m_hand, l2 = cfg.link_mass2, hand.hand_mass(), cfg.link_length2
    np.testing.assert_allclose(up.mass[1], m_link + m_hand, rtol=1e-9)
    np.testing.assert_allclose(rigid.mass[1], up.mass[1], rtol=1e-9)
    # Bare link 2: its own COM and inertia, as link 1 (the two links are built alike).
    c_link, i_link = float(rigid.com[0, 0]), float(rigid.inertia[0])
    c = (m_link * c_link + m_hand * l2) / (m_link + m_hand)
    np.testing.assert_allclose(up.com[1], [c, 0.0], atol=1e-9)
    i = i_link + m_link * (c_link - c) ** 2 + m_hand * (l2 - c) ** 2
    np.testing.assert_allclose(up.inertia[1], i, rtol=1e-6)
    assert abs(float(rigid.com[1, 1])) > 0.01  # the rigid hand sits off the link axis
    with pytest.raises(ValueError, match="hand_b"):
        swing_model.build_swing_model(cfg, hand_b="floppy")


def _derivatives(fd, p: acrobot.AcrobotParams, w: jax.Array, mu: jax.Array):
    """f, df/dw, Hess(mu . f) and d(mu . f)/dp of ``fd`` at the node w = (x, u) (5,)."""

    def f(v):
        return fd(p, v[:4], v[4:])

    grad_p = jax.grad(lambda pp: mu @ fd(pp, w[:4], w[4:]))(p)
    return f(w), jax.jacfwd(f)(w), jax.hessian(lambda v: mu @ f(v))(w), grad_p


_fast_derivatives = jax.jit(functools.partial(_derivatives, acrobot.forward_dynamics))
_reference_derivatives = jax.jit(functools.partial(_derivatives, acrobot.forward_dynamics_autodiff))
_written_derivatives = jax.jit(acrobot.dynamics_derivatives)


def _check_closed_form(p: acrobot.AcrobotParams, w: jax.Array, mu: jax.Array) -> None:
    fast = _fast_derivatives(p, w, mu)
    ref = _reference_derivatives(p, w, mu)
    written = _written_derivatives(p, w[:4], w[4:], mu)
    for a, b, c, tol in zip(fast[:3], ref[:3], written, (1e-10, 1e-9, 1e-8), strict=True):
        np.testing.assert_allclose(a, b, rtol=tol, atol=tol)
        np.testing.assert_allclose(c, b, rtol=tol, atol=tol)
    # The parameter gradient (used by the cost sensitivity) agrees as well.
    for a, b in zip(jax.tree.leaves(fast[3]), jax.tree.leaves(ref[3]), strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-8, atol=1e-9)


def test_closed_form_equals_autodiff_reference_with_derivatives():
    """The closed form used by the solver is the autodiff Lagrangian, to round-off,
    including its first and second derivatives (which the collocation Newton step uses),
    for random robots with off-axis centres of mass and servoed hands; so are the
    derivatives written out in :func:`acrobot.dynamics_derivatives`."""
    rng = np.random.default_rng(3)
    with enable_x64():
        for _ in range(20):
            p = acrobot.AcrobotParams(
                length1=jnp.asarray(rng.uniform(0.2, 0.4)),
                length2=jnp.asarray(rng.uniform(0.2, 0.4)),
                mass=jnp.asarray(rng.uniform(0.3, 1.5, 2)),
                com=jnp.asarray(rng.uniform(-0.2, 0.3, (2, 2))),
                inertia=jnp.asarray(rng.uniform(1e-3, 2e-2, 2)),
                armature=jnp.asarray(rng.uniform(0.0, 1e-2, 2)),
                damping=jnp.asarray(rng.uniform(0.0, 0.1, 2)),
                gravity=jnp.asarray(9.81),
                hand_mass=jnp.asarray(rng.uniform(0.0, 0.8)),
                hand_offset=jnp.asarray(rng.uniform(-0.06, 0.06, 2)),
            )
            x = np.concatenate([rng.uniform(-3, 3, 2), rng.uniform(-6, 6, 2)])
            w = jnp.asarray(np.concatenate([x, rng.uniform(-12, 12, 1)]))
            _check_closed_form(p, w, jnp.asarray(rng.normal(size=4)))


@pytest.mark.parametrize("changes", [{}, PERTURBED[0]])
def test_servo_hand_reaction_matches_mujoco_inverse_dynamics(changes):
    """In the "servo" swing model (hand B on its wrist hinge), the simplified model's
    accelerations with the hand kept upright need, by MuJoCo's inverse dynamics, no torque
    at the passive shoulder and exactly u at the elbow (the rest is the wrist servo's)."""
    m = swing_model.build_swing_model(default_robot().replace(**changes), hand_b="servo")
    d = mujoco.MjData(m)
    rng = np.random.default_rng(5)
    with enable_x64():
        p = swing_model.acrobot_params(m)
        fd = jax.jit(acrobot.forward_dynamics)
        worst = 0.0
        for _ in range(50):
            q = rng.uniform(-1.5, 1.5, 2)
            dq = rng.uniform(-6, 6, 2)
            u = rng.uniform(-12, 12)
            ddq = np.asarray(fd(p, jnp.asarray(np.concatenate([q, dq])), jnp.array([u])))[2:]
            qpos, qvel = servo.full_state(3, jnp.asarray(q), jnp.asarray(dq))
            d.qpos[:], d.qvel[:] = np.asarray(qpos), np.asarray(qvel)
            d.qacc[:] = [ddq[0], ddq[1], -(ddq[0] + ddq[1])]
            mujoco.mj_inverse(m, d)
            worst = max(worst, abs(d.qfrc_inverse[0]), abs(d.qfrc_inverse[1] - u))
    assert worst < 1e-8, worst
    # Without the reaction term (the point-mass model) the shoulder would need torque.
    assert float(p.hand_mass) > 0.5 and np.linalg.norm(np.asarray(p.hand_offset)) > 0.02
