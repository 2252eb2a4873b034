"""The reduced swing model, derived in code from the full MJCF, and its parameters.

:func:`derive_swing_model` edits the full model's ``MjSpec``:

* the planar root joints are deleted, so hand A is fixed upright on its bar
  with its grasp point on the bar axis; the passive wrist ``wrist_a`` is then
  exactly a hinge pinning the robot to the bar (the paper's shoulder, q1);
* every finger joint and (except in the ``"servo"`` mode) ``wrist_b`` are
  deleted, which leaves both hands rigid in the stated posture: all finger
  joints at 0 (open, straight) and hand B at wrist angle 0 (half-way between
  its release and catch orientations); the rigid bodies are then fused into
  their links;
* contacts are disabled and only the elbow motor remains (and the wrist_b
  motor in the ``"servo"`` mode, driven by :func:`controls`).

Masses, inertias, joint damping and armature are those of the full model,
never typed twice.  :func:`acrobot_params` reads the simplified model's
:class:`~brachx.robot.acrobot.AcrobotParams` from the compiled swing model.
"""

from __future__ import annotations

import mujoco
import numpy as np

from brachx.robot import hand, mjcf
from brachx.robot.acrobot import AcrobotParams
from brachx.robot.config import RobotConfig, default_robot

SWING_JOINTS = ("wrist_a", "elbow")


HAND_B_MODES = ("rigid", "upright", "servo")

DEFAULT_HAND_B = "servo"  # the swinging hand as the full model moves it (see below)


def check_hand_b(hand_b: str) -> str:
    """``hand_b`` if it names a swing-model mode, else a ValueError naming the modes."""
    if hand_b not in HAND_B_MODES:
        raise ValueError(f"hand_b = {hand_b!r}: choose one of {HAND_B_MODES}")
    return hand_b


def derive_swing_spec(
    full_xml: str, fuse: bool = True, hand_b: str = DEFAULT_HAND_B, old_bar_contact: bool = False
) -> mujoco.MjSpec:
    """MjSpec of the 2-DOF swing model derived from the full model's MJCF text.

    ``fuse=False`` keeps the unfused 37-body tree (the same dynamics, slower).

    ``hand_b`` says how the swinging hand moves with link 2:

    * ``"rigid"``: fixed to link 2 at its start-posture wrist angle (the
      paper's two rigid links);
    * ``"upright"``: as the full model's brachiation controller moves it,
      its wrist servoed so that the hand keeps its world orientation.  A hand
      that translates with the wrist point and never turns contributes
      exactly a point mass at the wrist (grasp point) to the arm's kinetic
      and potential energy (its COM offset is constant in the world frame, a
      constant in the potential), so it is merged as one.  Needs ``fuse``.
      This drops the torque the wrist servo must apply to keep the hand from
      turning (its centre of mass is off the wrist axis), whose reaction
      turns the arm: the full model departs from this one by tens of degrees
      within one swing.
    * ``"servo"``: the full model's hand B, rigid, on its wrist hinge
      ``wrist_b`` (nq = 3), whose motor runs the brachiation controller's
      tilt servo (:func:`controls`).  The simplified model of this mode is
      the point-mass one plus the servo's reaction
      (:func:`brachx.robot.acrobot.servo_reaction`).

    ``old_bar_contact`` (servo mode only) keeps one contact: hand B's palm
    against the bar it starts on (an explicit pair; every other contact stays
    off).  In the full model the released palm strikes that bar about 0.03 s
    into the swing (about 40 N for a few ms, 0.26 N s with the release
    motion), which is the largest remaining difference between the two models.
    """
    if old_bar_contact and hand_b != "servo":
        raise ValueError("old_bar_contact needs hand_b = 'servo'")
    if hand_b not in HAND_B_MODES:
        raise ValueError(f"hand_b = {hand_b!r}: choose one of {HAND_B_MODES}")
    if hand_b == "upright" and not fuse:
        raise ValueError("hand_b = 'upright' needs fuse=True (the hand becomes a point mass)")
    spec = mujoco.MjSpec.from_string(full_xml)
    removed = set(mjcf.ROOT_JOINTS) | (set() if hand_b == "servo" else {"wrist_b"})
    for prefix in mjcf.HANDS:
        removed |= set(hand.finger_joint_names(prefix))
    for act in list(spec.actuators):
        if act.target in removed or act.name == "wrist_a":
            spec.delete(act)
    for name in sorted(removed):
        spec.delete(spec.joint(name))
    for key in list(spec.keys):
        spec.delete(key)
    spec.option.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONTACT
    spec.modelname = "brachx_swing"
    cfg_q = _start_from_xml(spec)
    if hand_b == "servo":
        cfg_q = (*cfg_q, mjcf.upright_wrist_b(*cfg_q))
    spec.add_key(name="start", qpos=list(cfg_q))
    if fuse:
        fuse_rigid_bodies(spec, point_mass_subtree="hand_b" if hand_b == "upright" else None)
    if old_bar_contact:
        _old_bar_pair(spec)
    return spec


def _old_bar_pair(spec: mujoco.MjSpec) -> None:
    """Enable contacts for exactly one pair: hand B's palm and the bar nearest to its grasp
    point in the start posture (MJX supports capsule-box)."""
    m = spec.compile()
    d = mujoco.MjData(m)
    d.qpos[:] = m.key_qpos[0]
    mujoco.mj_kinematics(m, d)
    grasp = d.site("grasp_b").xpos
    bars = [m.geom(i) for i in range(m.ngeom) if m.geom(i).name.startswith("bar")]
    bar = min(bars, key=lambda b: np.linalg.norm(d.geom_xpos[b.id] - grasp))
    palm = m.geom("b_palm")
    for g in spec.geoms:
        g.contype, g.conaffinity = 0, 0
    spec.option.disableflags &= ~int(mujoco.mjtDisableBit.mjDSBL_CONTACT)
    # The pair gets what MuJoCo's mixing gives the two geoms in the full model (both have
    # the same solref/solimp there; friction: the larger of each).
    slide, spin, roll = np.maximum(bar.friction, palm.friction)
    spec.add_pair(
        geomname1=bar.name,
        geomname2=palm.name,
        condim=int(max(bar.condim[0], palm.condim[0])),
        friction=[slide, slide, spin, roll, roll],
        solref=bar.solref,
        solimp=bar.solimp,
    )


def fuse_rigid_bodies(spec: mujoco.MjSpec, point_mass_subtree: str | None = None) -> None:
    """Merge every joint-less leaf chain into its nearest moving (or root) ancestor.

    The compiler's own ``fusestatic`` misplaces the centre of mass of bodies
    below a rotated parent (hand B is mounted turned by 180 deg) in MuJoCo
    3.3.7, so the merge is done here: composite mass, centre of mass and
    principal inertia from the unfused compiled model at q = 0, and every
    geom and site re-attached to the absorbing body with its pose there.
    MJX then walks 4 bodies instead of 37.

    ``point_mass_subtree``: the bodies of that subtree enter their absorbing
    body as point masses at the subtree root's origin (no rotational inertia).
    """
    m = spec.compile()
    d = mujoco.MjData(m)
    mujoco.mj_kinematics(m, d)
    point: dict[int, np.ndarray] = {}
    if point_mass_subtree is not None:
        root = m.body(point_mass_subtree).id
        for b in range(m.nbody):
            a = b
            while a > 0 and a != root:
                a = int(m.body_parentid[a])
            if a == root:
                point[b] = d.xpos[root].copy()
    has_joint = np.zeros(m.nbody, bool)
    has_joint[m.jnt_bodyid] = True
    keep = np.zeros(m.nbody, bool)
    keep[0] = True
    for b in range(m.nbody):  # bodies with joints and all their ancestors are kept
        if has_joint[b]:
            a = b
            while a > 0 and not keep[a]:
                keep[a] = True
                a = int(m.body_parentid[a])
    keep[[int(m.body_parentid[b]) for b in range(1, m.nbody) if keep[b]]] = True

    def owner(b: int) -> int:
        while not keep[b]:
            b = int(m.body_parentid[b])
        return b

    groups: dict[int, list[int]] = {}
    for b in range(1, m.nbody):
        groups.setdefault(owner(b), []).append(b)
    geoms = [(g, owner(int(m.geom_bodyid[g]))) for g in range(m.ngeom)]
    sites = [(s, owner(int(m.site_bodyid[s]))) for s in range(m.nsite)]
    for b in range(1, m.nbody):  # delete the topmost absorbed bodies (whole subtrees)
        if not keep[b] and keep[int(m.body_parentid[b])]:
            spec.delete(spec.body(m.body(b).name))

    def local(kept: int, pos: np.ndarray, mat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        r = d.xmat[kept].reshape(3, 3)
        quat = np.empty(4)
        mujoco.mju_mat2Quat(quat, (r.T @ mat.reshape(3, 3)).ravel())
        return r.T @ (pos - d.xpos[kept]), quat

    for kept, members in groups.items():
        if kept == 0 or len(members) == 1 and members[0] == kept:
            continue
        mass, com, inertia = _composite_full(m, d, members, point)
        r = d.xmat[kept].reshape(3, 3)
        evals, evecs = np.linalg.eigh(r.T @ inertia @ r)
        if np.linalg.det(evecs) < 0:
            evecs[:, 0] *= -1
        body = spec.body(m.body(kept).name)
        body.mass = mass
        body.ipos, body.iquat = local(kept, com, r @ evecs)
        body.inertia = evals
        body.explicitinertial = True
    for g, kept in geoms:
        if int(m.geom_bodyid[g]) == kept:
            continue
        pos, quat = local(kept, d.geom_xpos[g], d.geom_xmat[g])
        parent = spec.worldbody if kept == 0 else spec.body(m.body(kept).name)
        parent.add_geom(
            name=m.geom(g).name,
            type=mujoco.mjtGeom(int(m.geom_type[g])),
            size=m.geom_size[g],
            pos=pos,
            quat=quat,
            rgba=m.geom_rgba[g],
            contype=0,
            conaffinity=0,
        )
    for s, kept in sites:
        if int(m.site_bodyid[s]) == kept:
            continue
        pos, quat = local(kept, d.site_xpos[s], d.site_xmat[s])
        parent = spec.worldbody if kept == 0 else spec.body(m.body(kept).name)
        parent.add_site(name=m.site(s).name, pos=pos, quat=quat, size=m.site_size[s])


def _composite_full(
    m: mujoco.MjModel,
    d: mujoco.MjData,
    bodies: list[int],
    point: dict[int, np.ndarray] | None = None,
):
    """Mass [kg], world centre of mass (3,) and world inertia (3, 3) about it.

    Bodies in ``point`` count as point masses at the given world positions.
    """
    point = point or {}
    masses = m.body_mass[bodies]
    mass = float(masses.sum())
    pos = np.array([point.get(b, d.xipos[b]) for b in bodies])
    com = (masses[:, None] * pos).sum(0) / mass
    inertia = np.zeros((3, 3))
    for b, p in zip(bodies, pos, strict=True):
        if b not in point:
            r = d.ximat[b].reshape(3, 3)
            inertia += r @ np.diag(m.body_inertia[b]) @ r.T
        off = p - com
        inertia += m.body_mass[b] * (off @ off * np.eye(3) - np.outer(off, off))
    return mass, com, inertia


def _start_from_xml(spec: mujoco.MjSpec) -> tuple[float, float]:
    # The full model's keyframe is gone by now; recompute the posture from the
    # geometry of the compiled arm so that it holds for any link lengths.
    m = spec.compile()
    d = mujoco.MjData(m)
    mujoco.mj_kinematics(m, d)
    l1 = float(np.linalg.norm(d.joint("elbow").xanchor - d.joint("wrist_a").xanchor))
    l2 = float(np.linalg.norm(d.site("grasp_b").xpos - d.joint("elbow").xanchor))
    bars = [m.geom(i) for i in range(m.ngeom) if m.geom(i).name.startswith("bar")]
    xs = sorted(float(b.pos[0]) for b in bars)
    spacing = xs[1] - xs[0]
    q1, q2 = mjcf.target_posture(RobotConfig(link_length1=l1, link_length2=l2, bar_spacing=spacing))
    return (-q1, -q2)


def build_swing_model(
    cfg: RobotConfig | None = None, hand_b: str = DEFAULT_HAND_B, old_bar_contact: bool = False
) -> mujoco.MjModel:
    """Compiled swing model (nq = 2: q1 = wrist_a, q2 = elbow; one actuator; ``"servo"``:
    nq = 3 with wrist_b and its motor); see ``hand_b`` and ``old_bar_contact`` in
    :func:`derive_swing_spec`."""
    xml = mjcf.mjcf_xml(cfg or default_robot())
    return derive_swing_spec(xml, hand_b=hand_b, old_bar_contact=old_bar_contact).compile()


def _in_subtree(m: mujoco.MjModel, b: int, root: int) -> bool:
    while b > 0:
        if b == root:
            return True
        b = int(m.body_parentid[b])
    return False


def _rigid_groups(m: mujoco.MjModel) -> tuple[list[int], list[int]]:
    """Bodies that move with q1 only (link 1) and with q2 (link 2 and hand B)."""
    j1, j2 = (m.joint(n).id for n in SWING_JOINTS)
    b1, b2 = int(m.jnt_bodyid[j1]), int(m.jnt_bodyid[j2])
    group2 = [b for b in range(m.nbody) if _in_subtree(m, b, b2)]
    group1 = [b for b in range(m.nbody) if _in_subtree(m, b, b1) and b not in group2]
    return group1, group2


def planar_composite(
    m: mujoco.MjModel, d: mujoco.MjData, bodies: list[int]
) -> tuple[float, np.ndarray, float]:
    """Mass [kg], world centre of mass (3,) [m] and inertia about y through it [kg m^2]."""
    masses = m.body_mass[bodies]
    mass = float(masses.sum())
    com = (masses[:, None] * d.xipos[bodies]).sum(0) / mass
    iyy = 0.0
    for b in bodies:
        r = d.ximat[b].reshape(3, 3)
        inertia_world = r @ np.diag(m.body_inertia[b]) @ r.T
        dx, _, dz = d.xipos[b] - com
        iyy += inertia_world[1, 1] + m.body_mass[b] * (dx * dx + dz * dz)
    return mass, com, iyy


def acrobot_params(m: mujoco.MjModel, dtype=np.float64) -> AcrobotParams:
    """Simplified-model parameters read from the compiled swing model ``m``.

    Evaluated at q = 0, where both links hang straight down, so the link
    frame's "along" axis is world -z and its "across" axis is world +x.
    """
    d = mujoco.MjData(m)
    d.qpos[:] = 0
    servo = m.nq == 3
    if servo:  # hand B upright, as its servo keeps it
        d.qpos[2] = mjcf.upright_wrist_b(0.0, 0.0)
    mujoco.mj_kinematics(m, d)
    mujoco.mj_comPos(m, d)
    pivot = d.joint("wrist_a").xanchor.copy()
    elbow = d.joint("elbow").xanchor.copy()
    grasp = d.site("grasp_b").xpos.copy()
    g1, g2 = _rigid_groups(m)
    m1, c1, i1 = planar_composite(m, d, g1)
    hand_mass, hand_offset = 0.0, np.zeros(2)
    if servo:
        wrist = d.joint("wrist_b").xanchor.copy()
        if np.linalg.norm(wrist - grasp) > 1e-9:
            raise ValueError(f"wrist_b axis {wrist} is not at the grasp point {grasp}")
        hand_bodies = [b for b in g2 if _in_subtree(m, b, m.body("hand_b").id)]
        point = {b: wrist for b in hand_bodies}
        m2, c2, inertia = _composite_full(m, d, g2, point)
        i2 = float(inertia[1, 1])
        hand_mass, hand_com, _ = _composite_full(m, d, hand_bodies)
        hand_offset = (hand_com - wrist)[[0, 2]]
    else:
        m2, c2, i2 = planar_composite(m, d, g2)
    dofs = [int(m.jnt_dofadr[m.joint(n).id]) for n in SWING_JOINTS]
    return link_params(
        m, (pivot, elbow, grasp), ((m1, c1, i1), (m2, c2, i2)), dofs, dtype, hand_mass, hand_offset
    )


def link_params(
    m: mujoco.MjModel,
    points: tuple[np.ndarray, np.ndarray, np.ndarray],
    links: tuple[tuple[float, np.ndarray, float], tuple[float, np.ndarray, float]],
    dofs: list[int],
    dtype=np.float64,
    hand_mass: float = 0.0,
    hand_offset: np.ndarray | None = None,
) -> AcrobotParams:
    """:class:`AcrobotParams` from the world pivot, elbow and grasp point (3,) [m] and each
    link's (mass [kg], world centre of mass (3,) [m], inertia about y [kg m^2]), read with
    both links hanging straight down (the "along" axis world -z, "across" world +x);
    armature and damping of the two joints ``dofs``."""
    pivot, elbow, grasp = points
    (m1, c1, i1), (m2, c2, i2) = links

    def local(c: np.ndarray, origin: np.ndarray) -> list[float]:
        return [origin[2] - c[2], c[0] - origin[0]]  # (along, across)

    arr = lambda v: np.asarray(v, dtype=dtype)  # noqa: E731
    return AcrobotParams(
        length1=arr(np.linalg.norm(elbow - pivot)),
        length2=arr(np.linalg.norm(grasp - elbow)),
        mass=arr([m1, m2]),
        com=arr([local(c1, pivot), local(c2, elbow)]),
        inertia=arr([i1, i2]),
        armature=arr(m.dof_armature[dofs]),
        damping=arr(m.dof_damping[dofs]),
        gravity=arr(-m.opt.gravity[2]),
        hand_mass=arr(hand_mass),
        hand_offset=arr(np.zeros(2) if hand_offset is None else hand_offset),
    )


def params_for(
    cfg: RobotConfig | None = None, dtype=np.float64, hand_b: str = DEFAULT_HAND_B
) -> AcrobotParams:
    """Build the swing model for ``cfg`` and read its parameters."""
    return acrobot_params(build_swing_model(cfg, hand_b), dtype=dtype)
