"""The full MJCF: structure, masses, postures, contacts, and the generated file."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from brachx.robot import hand, mjcf, swing_model
from brachx.robot.config import default_robot

ALLEGRO_RANGES = {  # joint ranges of the Allegro hand (Menagerie wonik_allegro) [rad]
    "ff_j0": (-0.47, 0.47),
    "ff_j1": (-0.196, 1.61),
    "ff_j2": (-0.174, 1.709),
    "ff_j3": (-0.227, 1.618),
    "th_j0": (0.263, 1.396),
    "th_j1": (-0.105, 1.163),
    "th_j2": (-0.189, 1.644),
    "th_j3": (-0.162, 1.719),
}


def test_structure(full_model):
    m = full_model
    assert (m.nq, m.nv, m.nu) == (38, 38, 35)
    for prefix in mjcf.HANDS:
        names = hand.finger_joint_names(prefix)
        assert len(names) == 16
        for n in names:
            j = m.joint(n)
            assert m.jnt_type[j.id] == mujoco.mjtJoint.mjJNT_HINGE
            assert m.dof_damping[m.jnt_dofadr[j.id]] > 0
            assert m.actuator(n).trntype == mujoco.mjtTrn.mjTRN_JOINT
        for key, (lo, hi) in ALLEGRO_RANGES.items():
            np.testing.assert_allclose(m.jnt_range[m.joint(prefix + key).id], (lo, hi))
    assert m.neq == 0, "no equality constraint may hold the robot"
    assert m.opt.cone == mujoco.mjtCone.mjCONE_PYRAMIDAL


def test_masses(full_model, cfg):
    m = full_model
    assert math.isclose(hand.hand_mass(), 0.6444, abs_tol=1e-4)
    link1 = m.body_mass[m.body("link1").id]
    hand_a = m.body_subtreemass[m.body("hand_a").id] - m.body_subtreemass[m.body("link1").id]
    assert math.isclose(link1 + hand_a, 1.1, abs_tol=0.01)
    assert math.isclose(m.body_subtreemass[m.body("link2").id], 1.1, abs_tol=0.01)
    palm = m.body_mass[m.body("hand_a").id]
    assert math.isclose(palm, 0.3514, abs_tol=1e-6)


def test_start_keyframe_puts_hands_on_adjacent_bars(full_model, cfg):
    m = full_model
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, m.key("start").id)
    mujoco.mj_kinematics(m, d)
    bars = mjcf.bar_positions(cfg)
    ga, gb = d.site("grasp_a").xpos, d.site("grasp_b").xpos
    np.testing.assert_allclose(ga[[0, 2]], bars[cfg.first_bar], atol=1e-9)
    np.testing.assert_allclose(gb[[0, 2]], bars[cfg.first_bar - 1], atol=1e-9)
    assert math.isclose(cfg.spacing, math.sqrt(2) * cfg.link_length1)
    # Paper's postures: (-45, -90) deg -> (+45, +90) deg for equal links.
    np.testing.assert_allclose(np.degrees(mjcf.start_posture(cfg)), (-45, -90), atol=1e-9)
    np.testing.assert_allclose(np.degrees(mjcf.target_posture(cfg)), (45, 90), atol=1e-9)
    # Hand B is upright like hand A, so both hook their bars the same way.
    np.testing.assert_allclose(d.body("hand_b").xmat, d.body("hand_a").xmat, atol=1e-9)


@pytest.mark.parametrize("changes", [{}, dict(link_length1=0.33, link_length2=0.28)])
def test_target_posture_reaches_next_bar(changes):
    cfg = default_robot().replace(**changes)
    m = swing_model.build_swing_model(cfg, hand_b="rigid")
    d = mujoco.MjData(m)
    for posture, dx in ((mjcf.start_posture(cfg), -1), (mjcf.target_posture(cfg), 1)):
        d.qpos[:] = posture
        mujoco.mj_kinematics(m, d)
        off = d.site("grasp_b").xpos - d.joint("wrist_a").xanchor
        np.testing.assert_allclose(off[[0, 2]], (dx * cfg.spacing, 0.0), atol=1e-9)
    np.testing.assert_allclose(m.key("start").qpos, mjcf.start_posture(cfg), atol=1e-9)


def test_only_hand_geoms_collide_and_only_with_bars(full_model):
    m = full_model
    colliding = set()
    for g1 in range(m.ngeom):
        for g2 in range(g1 + 1, m.ngeom):
            if (m.geom_contype[g1] & m.geom_conaffinity[g2]) or (
                m.geom_contype[g2] & m.geom_conaffinity[g1]
            ):
                colliding.add((m.geom(g1).name, m.geom(g2).name))
    assert colliding
    for a, b in colliding:
        bar, other = (a, b) if a.startswith("bar") else (b, a)
        assert bar.startswith("bar") and other[:2] in ("a_", "b_"), (a, b)
    hand_geoms = {o for pair in colliding for o in pair if not o.startswith("bar")}
    assert {"a_palm", "a_ff_distal_tip", "b_th_distal_tip", "b_mf_medial"} <= hand_geoms
    assert m.nmocap == 0


def test_bar_row_generated_from_config():
    cfg = default_robot().replace(bar_count=9, bar_radius=0.015, bar_spacing=0.4, first_bar=2)
    m = mjcf.build_full_model(cfg)
    bars = [m.geom(i) for i in range(m.ngeom) if m.geom(i).name.startswith("bar")]
    assert len(bars) == 9
    xs = sorted(float(b.pos[0]) for b in bars)
    np.testing.assert_allclose(np.diff(xs), 0.4)
    assert all(math.isclose(float(b.size[0]), 0.015) for b in bars)
    assert math.isclose(xs[2], 0.0, abs_tol=1e-12)


def test_shipped_mjcf_is_the_generated_one():
    assert mjcf.DEFAULT_MJCF.read_text() == mjcf.mjcf_xml(default_robot()), (
        "mjcf/brachiator.xml is stale: run python -c 'from brachx import model;"
        " mjcf.write_default_mjcf()'"
    )
    m = mujoco.MjModel.from_xml_path(str(mjcf.DEFAULT_MJCF))
    assert m.nq == 38


def test_swing_model_is_derived(swing, full_model):
    assert (swing.nq, swing.nu) == (2, 1)
    assert swing.actuator(0).name == "elbow"
    assert swing.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_CONTACT
    moving = full_model.body_subtreemass[full_model.body("link1").id]
    assert math.isclose(swing.body_subtreemass[swing.body("link1").id], moving, rel_tol=1e-12)
    np.testing.assert_allclose(
        swing.actuator_ctrlrange[0], full_model.actuator_ctrlrange[full_model.actuator("elbow").id]
    )
