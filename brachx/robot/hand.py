"""A 16-DOF Allegro-style hand built from primitive geoms (MJCF text).

Kinematics, joint ranges, collision primitives and masses follow the public
MuJoCo Menagerie ``wonik_allegro`` right hand (BSD-2-Clause); the meshes are
replaced by boxes and capsules and every segment gets an explicit inertial
(box inertia of its collision primitive), so nothing is downloaded.

Palm frame P (the Menagerie palm frame): fingers point along +z from the
knuckle line at z = 0, the palm's front (grasping) face looks along +x, and
the index finger sits at +y.  Flexion joints turn about +y, so positive
flexion curls a finger towards +x.  The hand *body* frame is P translated so
that its origin is the grasp point ``grasp_point_palm`` (the bar axis when
the hand is closed on a bar); the wrist hinge sits there.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

# Where a bar's axis sits in the palm frame when the hand hooks it, for a bar of
# radius r: 1 mm in front of the palm's front face (x = -0.0093 + 0.0204 m) and just
# below the knuckle line, so that the proximal phalanges close over the bar and the
# medial and distal ones wrap its far side.  Found with the closing experiment that
# tests/control/test_grasp_hold.py checks (a higher bar, level with the proximal
# phalanges, let the robot slide out of the hook by 6 cm).
GRASP_Z_PALM = -0.010  # [m]
PALM_FRONT_X = 0.0111  # [m] front face of the palm box


def grasp_point_palm(bar_radius: float) -> np.ndarray:
    """Grasp point (3,) [m] in the palm frame for a bar of ``bar_radius`` [m]."""
    return np.array([PALM_FRONT_X + bar_radius + 0.001, 0.0, GRASP_Z_PALM])


@dataclass(frozen=True)
class _Segment:
    name: str
    half: tuple[float, float, float]  # box half-sizes [m]
    mass: float  # [kg]


# Finger segments (index, middle, ring): base (abduction), proximal, medial, distal.
_FINGER_SEGMENTS = (
    _Segment("base", (0.0098, 0.01375, 0.0082), 0.0072),
    _Segment("proximal", (0.0098, 0.01375, 0.027), 0.0273),
    _Segment("medial", (0.0098, 0.01375, 0.0192), 0.0185),
    _Segment("distal", (0.0098, 0.01375, 0.008), 0.0075 + 0.0068),  # + tip
)
# Distance from each joint to the next along the finger's z [m].
_FINGER_OFFSETS = (0.0164, 0.054, 0.0384)
_FINGER_TIP = 0.0267  # distal joint to fingertip site [m]
_FINGER_RANGES = ((-0.47, 0.47), (-0.196, 1.61), (-0.174, 1.709), (-0.227, 1.618))
# (name, position in P [m], rotation about P's x [deg])
_FINGER_BASES = (
    ("ff", (0.0, 0.0435, -0.001542), -5.0),
    ("mf", (0.0, 0.0, 0.0007), 0.0),
    ("rf", (0.0, -0.0435, -0.001542), 5.0),
)

_THUMB_SEGMENTS = (
    _Segment("base", (0.0179, 0.017, 0.02275), 0.0383),
    _Segment("proximal", (0.0098, 0.01375, 0.00885), 0.0072),
    _Segment("medial", (0.0098, 0.01375, 0.0257), 0.0225),
    _Segment("distal", (0.0098, 0.01375, 0.0157), 0.0163 + 0.0068),
)
_THUMB_BASE_POS = (-0.0182, 0.019333, -0.045987)
_THUMB_BASE_QUAT = (0.477714, -0.521334, -0.521334, -0.477714)
_THUMB_J1_POS = (-0.027, 0.005, 0.0399)
_THUMB_OFFSETS = (0.0177, 0.0514)
_THUMB_TIP = 0.0423
_THUMB_RANGES = ((0.263, 1.396), (-0.105, 1.163), (-0.189, 1.644), (-0.162, 1.719))

_PALM_HALF = (0.0204, 0.0565, 0.0475)
_PALM_POS = (-0.0093, 0.0, -0.0475)
_PALM_MASS = 0.3514

FINGERS = ("ff", "mf", "rf", "th")
JOINTS_PER_FINGER = 4
HAND_DOF = 16


def _box_inertia(mass: float, half: tuple[float, float, float]) -> tuple[float, float, float]:
    a, b, c = half
    return (mass / 3 * (b * b + c * c), mass / 3 * (a * a + c * c), mass / 3 * (a * a + b * b))


def hand_mass() -> float:
    """Total mass of one hand [kg] (0.6444 kg, as the Menagerie hand)."""
    finger = sum(s.mass for s in _FINGER_SEGMENTS)
    thumb = sum(s.mass for s in _THUMB_SEGMENTS)
    return _PALM_MASS + 3 * finger + thumb


def _fmt(v) -> str:
    return " ".join(f"{x:.6g}" for x in v)


def _inertial(seg: _Segment, pos: tuple[float, float, float]) -> str:
    return (
        f'<inertial pos="{_fmt(pos)}" mass="{seg.mass:.6g}"'
        f' diaginertia="{_fmt(_box_inertia(seg.mass, seg.half))}"/>'
    )


def _segment_geoms(p: str, name: str, seg: _Segment, collide: bool, tip_z: float | None) -> str:
    """Box of a segment (centred at +half along z) and, for distal ones, a tip capsule."""
    cls = "hand_contact" if collide else "hand_visual"
    centre = (0.0, 0.0, seg.half[2])
    out = [
        _inertial(seg, centre),
        f'<geom name="{p}{name}" class="{cls}" type="box" size="{_fmt(seg.half)}"'
        f' pos="{_fmt(centre)}"/>',
    ]
    if tip_z is not None:
        out.append(
            f'<geom name="{p}{name}_tip" class="hand_contact" type="capsule" size="0.012 0.01"'
            f' pos="0 0 {tip_z:.6g}"/>'
        )
    return "\n".join(out)


def _quat_about_x(deg: float) -> tuple[float, float, float, float]:
    h = math.radians(deg) / 2
    return (math.cos(h), math.sin(h), 0.0, 0.0)


def _finger(p: str, f: str, pos, rot_deg: float) -> str:
    """One index/middle/ring finger: j0 abduction (z), then three flexion joints (y)."""
    names = [s.name for s in _FINGER_SEGMENTS]
    axes = ("0 0 1", "0 1 0", "0 1 0", "0 1 0")
    xml = []
    offsets = (0.0,) + _FINGER_OFFSETS
    for i, seg in enumerate(_FINGER_SEGMENTS):
        body_pos = _fmt(pos) if i == 0 else f"0 0 {offsets[i]:.6g}"
        quat = f' quat="{_fmt(_quat_about_x(rot_deg))}"' if i == 0 else ""
        lo, hi = _FINGER_RANGES[i]
        xml.append(
            f'<body name="{p}{f}_{names[i]}" pos="{body_pos}"{quat}>'
            f'<joint name="{p}{f}_j{i}" class="finger" axis="{axes[i]}" range="{lo} {hi}"/>'
        )
        tip = 0.019 if seg.name == "distal" else None
        xml.append(_segment_geoms(p, f"{f}_{seg.name}", seg, collide=i > 0, tip_z=tip))
        if i == 3:
            xml.append(f'<site name="{p}{f}_tip" pos="0 0 {_FINGER_TIP}" size="0.004"/>')
    xml.append("</body>" * len(_FINGER_SEGMENTS))
    return "\n".join(xml)


def _thumb(p: str, base_pos) -> str:
    """Thumb: j0 about -x at the base, j1 about z, j2 and j3 about y."""
    names = [s.name for s in _THUMB_SEGMENTS]
    positions = (_fmt(base_pos), _fmt(_THUMB_J1_POS)) + tuple(
        f"0 0 {o:.6g}" for o in _THUMB_OFFSETS
    )
    axes = ("-1 0 0", "0 0 1", "0 1 0", "0 1 0")
    xml = []
    for i, seg in enumerate(_THUMB_SEGMENTS):
        quat = f' quat="{_fmt(_THUMB_BASE_QUAT)}"' if i == 0 else ""
        lo, hi = _THUMB_RANGES[i]
        xml.append(
            f'<body name="{p}th_{names[i]}" pos="{positions[i]}"{quat}>'
            f'<joint name="{p}th_j{i}" class="finger" axis="{axes[i]}" range="{lo} {hi}"/>'
        )
        tip = 0.035 if seg.name == "distal" else None
        if seg.name == "base":
            # The Menagerie thumb base box sits between j0 and j1.
            centre = tuple(0.5 * c for c in _THUMB_J1_POS)
            xml.append(_inertial(seg, centre))
            xml.append(
                f'<geom name="{p}th_base" class="hand_visual" type="box"'
                f' size="{_fmt(seg.half)}" pos="{_fmt(centre)}"/>'
            )
        else:
            xml.append(_segment_geoms(p, f"th_{seg.name}", seg, collide=True, tip_z=tip))
        if i == 3:
            xml.append(f'<site name="{p}th_tip" pos="0 0 {_THUMB_TIP}" size="0.004"/>')
    xml.append("</body>" * len(_THUMB_SEGMENTS))
    return "\n".join(xml)


def finger_joint_names(prefix: str) -> list[str]:
    """The 16 finger joint names of the hand with ``prefix``, in actuator order."""
    return [f"{prefix}{f}_j{i}" for f in FINGERS for i in range(JOINTS_PER_FINGER)]


def hand_children_xml(prefix: str, bar_radius: float) -> str:
    """Geoms, sites and finger bodies of one hand, in the hand body frame.

    The hand body frame is the palm frame shifted so that the grasp point is
    its origin; everything here is placed at ``palm - grasp_point``.
    """
    g = grasp_point_palm(bar_radius)
    seg = _Segment("palm", _PALM_HALF, _PALM_MASS)
    shift = lambda p: tuple(np.asarray(p) - g)  # noqa: E731  palm frame -> hand body frame
    # Offsets are applied explicitly rather than with an MJCF <frame>: the
    # compiler's fusestatic (used by the swing model) misplaces bodies in frames.
    body = [
        _inertial(seg, shift(_PALM_POS)),
        f'<geom name="{prefix}palm" class="hand_contact" type="box" size="{_fmt(_PALM_HALF)}"'
        f' pos="{_fmt(shift(_PALM_POS))}"/>',
    ]
    for f, pos, rot in _FINGER_BASES:
        body.append(_finger(prefix, f, shift(pos), rot))
    body.append(_thumb(prefix, shift(_THUMB_BASE_POS)))
    return "\n".join(body)
