"""Bar courses: bars at their own positions (x, z) in the plane, given or drawn, and checked.

A course is an array ``bars`` (B, 2) of bar axis positions [m] in the order the robot
meets them.  Bar 0 is the bar hand B has just let go of when an episode starts (it is
seated in hand B, :func:`brachx.envs.brachiation.seat_old_bar`), bar 1 is the bar hand A
holds at the start (``RobotConfig.first_bar`` = 1), and bars 2 .. B-1 are the handholds,
one per swing: swing k goes from bar k + 1 to bar k + 2, so a course of H handholds has
B = H + 2 bars.

:class:`CourseSpec` is the seeded distribution of :func:`draw_courses`: every gap (the
horizontal distance to the next bar) uniform in ``[gap_min, gap_max]`` and every height
step uniform in ``[step_min, step_max]``.  Bars 0 and 1 are where the robot's row puts them
(bar 1 at x = 0, z = ``bar_height``; bar 0 one nominal spacing behind), so the start posture
is the row's.

:func:`check_course` is the one place a course is judged buildable for a robot; it names the
first bad bar with its index and values.  A bar is refused when it is not finite, overlaps
or duplicates its neighbour, is not ahead of the bar before it, lies closer to it than the
elbow can fold (the inverse kinematics would need more than ``elbow_range_deg``), lies beyond
``REACH_FRACTION`` of the robot's reach ``l1 + l2``, or hangs the robot into the floor.
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from brachx.robot.config import ConfigError, RobotConfig, default_robot

# A gap longer than this fraction of l1 + l2 leaves the arm nearly straight at the catch
# (the elbow within about 16 deg of straight for equal links): the swinging hand can no
# longer rise to the bar from below, and the inverse kinematics is near its singularity.
REACH_FRACTION = 0.97  # [-]
FLOOR_CLEARANCE = 0.3  # the bar axis must be this far above the hanging robot's length [m]
# A flight gap (crossed by a ricochetal move, brachx.trajopt.ricochet) may put its bar up to
# this many times l1 + l2 from the one before; whether a move crosses it is the NLP's to say.
FLIGHT_REACH = 2.0  # [-]
# Of the single swings drawn over a course distribution (:func:`draw_swings`, the conditioned
# policy's experts), this share is a course's first swing, from the row's start posture; the
# rest start where the catch of a drawn previous gap left the robot.
FIRST_FRACTION = 0.25  # [-]


@dataclasses.dataclass(frozen=True)
class CourseSpec:
    """The distribution of random courses (SI units)."""

    handholds: int = 20  # bars to catch, one per swing [-]
    gap_min: float = 0.30  # horizontal distance to the next bar [m]
    gap_max: float = 0.52  # [m]
    step_min: float = -0.08  # height of the next bar above the current one [m]
    step_max: float = 0.08  # [m]

    def validate(self) -> CourseSpec:
        """``self`` if the ranges are finite, non-empty and ordered, else a ConfigError."""
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if f.name == "handholds":
                if not isinstance(v, int) or isinstance(v, bool) or v < 1:
                    raise ConfigError(f"CourseSpec.handholds must be an int >= 1, got {v!r}")
            elif not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v):
                raise ConfigError(f"CourseSpec.{f.name} must be a finite number, got {v!r}")
        if not 0 < self.gap_min <= self.gap_max:
            raise ConfigError(
                f"CourseSpec gap range [{self.gap_min}, {self.gap_max}] m is empty, inverted"
                " or not positive"
            )
        if not self.step_min <= self.step_max:
            raise ConfigError(
                f"CourseSpec step range [{self.step_min}, {self.step_max}] m is inverted"
            )
        return self


def row_course(cfg: RobotConfig | None = None, handholds: int | None = None) -> np.ndarray:
    """(B, 2) the robot's own row as a course: equal spacing, one height [m]."""
    cfg = cfg or default_robot()
    n = cfg.bar_count - 2 if handholds is None else int(handholds)
    k = np.arange(n + 2) - 1.0
    return np.stack([k * cfg.spacing, np.full(n + 2, cfg.bar_height)], axis=1)


def flight_row(cfg: RobotConfig, gap: float, flights: int = 1) -> np.ndarray:
    """(flights + 3, 2) bars of ricochetal moves [m]: the old one (one spacing behind), the
    holding one at x = 0, ``flights`` targets ``gap`` apart at its height, one spacing past
    the last (check it with :func:`check_course` and ``flight=True``)."""
    s, h = cfg.spacing, cfg.bar_height
    x = [-s, 0.0, *(gap * (i + 1) for i in range(flights)), gap * flights + s]
    return np.array([[xi, h] for xi in x])


TRIES = 16  # height-step sequences drawn per course; the first that keeps off the floor


def draw_courses(spec: CourseSpec, n: int, seed: int, cfg: RobotConfig | None = None) -> np.ndarray:
    """(n, handholds + 2, 2) courses drawn from ``spec`` with ``seed`` [m], each checked
    against ``cfg`` (default: the nominal robot).

    Gaps and steps are independent uniform draws.  A course whose heights would come within
    reach of the floor (a long run of downward steps) takes the next of ``TRIES`` step
    sequences drawn for it, so the steps are drawn from the range given the floor.
    """
    spec = spec.validate()
    if n < 1:
        raise ConfigError(f"number of courses n = {n} must be >= 1")
    cfg = cfg or default_robot()
    problem = spec_problem(spec, cfg)
    if problem:
        raise ConfigError(f"CourseSpec.{'/'.join(problem[0])}: {problem[1]}")
    h = spec.handholds
    k_gap, k_step = jax.random.split(jax.random.key(seed))
    u = lambda key, shape, lo, hi: np.asarray(  # noqa: E731
        jax.random.uniform(key, shape, jnp.float32, lo, hi), np.float64
    )
    gaps_ = u(k_gap, (n, h), spec.gap_min, spec.gap_max)
    steps = u(k_step, (n, TRIES, h), spec.step_min, spec.step_max)
    heights = cfg.bar_height + np.cumsum(steps, axis=2)  # (n, TRIES, h)
    clear = np.all(heights > floor_height(cfg), axis=2)
    if not clear.any(axis=1).all():
        i = int(np.flatnonzero(~clear.any(axis=1))[0])
        raise ConfigError(
            f"CourseSpec.step_min: course {i}'s {TRIES} draws of {h} steps in"
            f" [{spec.step_min}, {spec.step_max}] m all hang the robot into the floor"
        )
    z_hold = heights[np.arange(n), np.argmax(clear, axis=1)]
    start = row_course(cfg, 0)  # bars 0 and 1
    x = np.concatenate([np.broadcast_to(start[:, 0], (n, 2)), np.cumsum(gaps_, axis=1)], axis=1)
    z = np.concatenate([np.broadcast_to(start[:, 1], (n, 2)), z_hold], axis=1)
    courses = np.stack([x, z], axis=-1)
    for i, c in enumerate(courses):
        check_course(c, cfg, f"course {i}")
    return courses


def floor_height(cfg: RobotConfig) -> float:
    """The lowest bar height [m] the robot can hang from: its length plus a clearance."""
    return cfg.link_length1 + cfg.link_length2 + FLOOR_CLEARANCE


def _limits(cfg: RobotConfig) -> tuple[float, float, float]:
    """(overlap, closest, farthest) bar-to-bar distances [m] of :func:`check_course`."""
    l1, l2 = cfg.link_length1, cfg.link_length2
    fold = math.radians(cfg.elbow_range_deg)
    closest = math.sqrt(l1 * l1 + l2 * l2 + 2 * l1 * l2 * math.cos(fold))  # elbow at its limit
    return 2 * cfg.bar_radius + 0.01, closest, REACH_FRACTION * (l1 + l2)


def spec_problem(
    spec: CourseSpec, cfg: RobotConfig | None = None
) -> tuple[tuple[str, ...], str] | None:
    """(fields, why) for the first combination of ``spec``'s ranges that can draw a bar
    ``cfg`` cannot take (out of reach at the widest gap and steepest step, too close at the
    narrowest), or None."""
    cfg = cfg or default_robot()
    overlap, closest, reach = _limits(cfg)
    steep = max(abs(spec.step_min), abs(spec.step_max))
    far = math.hypot(spec.gap_max, steep)
    if far > reach:
        return (
            ("gap_max", "step_min", "step_max"),
            f"{spec.gap_max} m gaps with {steep} m steps put bars {far:.4f} m apart, beyond"
            f" {REACH_FRACTION} x (l1 + l2) = {reach:.4f} m",
        )
    flat = (
        0.0 if spec.step_min <= 0 <= spec.step_max else min(abs(spec.step_min), abs(spec.step_max))
    )
    near = math.hypot(spec.gap_min, flat)
    if near < max(overlap, closest):
        return (
            ("gap_min", "step_min", "step_max"),
            f"{spec.gap_min} m gaps put bars {near:.4f} m apart; the elbow folds to"
            f" {closest:.4f} m at most",
        )
    return None


def gaps(bars: np.ndarray) -> np.ndarray:
    """(B - 1, 2) offsets (dx, dz) of every bar from the one before it [m]."""
    bars = np.asarray(bars, np.float64)
    return bars[1:] - bars[:-1]


def check_course(
    bars: np.ndarray, cfg: RobotConfig | None = None, name: str = "course", flight: bool = False
):
    """``bars`` (B, 2) as float64 if ``cfg`` can brachiate along them, else a ConfigError
    naming the first bad bar (index and values) of ``name``.  With ``flight``, bars beyond
    reach are flight gaps, refused only past ``FLIGHT_REACH`` x (l1 + l2)."""
    cfg = cfg or default_robot()
    b = np.asarray(bars, np.float64)
    if b.ndim != 2 or b.shape[1] != 2 or b.shape[0] < 3:
        raise ConfigError(f"{name}: bars must be a (B >= 3, 2) array of (x, z) [m], got {b.shape}")
    bad = np.flatnonzero(~np.all(np.isfinite(b), axis=1))
    if bad.size:
        i = int(bad[0])
        raise ConfigError(f"{name}: bar {i} at {b[i].tolist()} is not finite")
    overlap, closest, reach = _limits(cfg)
    lowest = floor_height(cfg)
    for i in range(1, len(b)):
        dx, dz = b[i] - b[i - 1]
        d = math.hypot(dx, dz)
        where = f"{name}: bar {i} at ({b[i, 0]:.4f}, {b[i, 1]:.4f}) m"
        gap = f"{d:.4f} m from bar {i - 1}"
        if d < overlap:
            raise ConfigError(f"{where} overlaps bar {i - 1} ({gap})")
        if dx <= 0:
            raise ConfigError(f"{where} is not ahead of bar {i - 1} (dx = {dx:.4f} m)")
        if d < closest:
            raise ConfigError(
                f"{where} is too close: {gap}, the elbow folds to {closest:.4f} m at most"
            )
        if d > reach and not flight:
            raise ConfigError(
                f"{where} is out of reach: {gap}, more than {REACH_FRACTION} x (l1 + l2)"
                f" = {reach:.4f} m"
            )
        far = FLIGHT_REACH * (cfg.link_length1 + cfg.link_length2)
        if flight and d > far:
            raise ConfigError(
                f"{where} is beyond any flight: {gap}, more than {FLIGHT_REACH} x (l1 + l2)"
                f" = {far:.4f} m"
            )
    low = np.flatnonzero(b[:, 1] <= lowest)
    if low.size:
        i = int(low[0])
        raise ConfigError(
            f"{name}: bar {i} at height {b[i, 1]:.4f} m hangs the robot into the floor"
            f" (at least {lowest:.2f} m)"
        )
    return b


def reach_posture(l1: float, l2: float, dx: float, dz: float) -> tuple[float, float]:
    """(q1, q2) [rad], elbow down (q2 >= 0), that puts the swinging grasp point at (dx, dz)
    [m] from the pivot: the planar two-link inverse kinematics (angles from the downward
    vertical about world -y, as :mod:`brachx.robot.acrobot`)."""
    d2 = dx * dx + dz * dz
    c2 = (d2 - l1 * l1 - l2 * l2) / (2 * l1 * l2)
    q2 = math.acos(max(-1.0, min(1.0, c2)))
    q1 = math.atan2(dx, -dz) - math.atan2(l2 * math.sin(q2), l1 + l2 * math.cos(q2))
    return (q1, q2)


def reach_elbow(l1: jax.Array, l2: jax.Array, dx: jax.Array, dz: jax.Array) -> jax.Array:
    """The elbow angle (q2 >= 0) [rad] of :func:`reach_posture`, in JAX (traced inputs: links
    ``l1``, ``l2`` and the bar's offset ``dx``, ``dz`` [m]); a plan's final elbow angle."""
    c2 = (dx * dx + dz * dz - l1 * l1 - l2 * l2) / (2 * l1 * l2)
    return jnp.arccos(jnp.clip(c2, -1.0, 1.0))


def swapped_frame(q: tuple[float, float]) -> tuple[float, float]:
    """The posture ``q`` (q1, q2) [rad] of the old holding frame seen from the other hand
    once it holds: q1' = q1 + q2 + pi (wrapped), q2' = -q2."""
    q1 = math.remainder(q[0] + q[1] + math.pi, 2 * math.pi)
    return (q1, -q[1])


class Swings(NamedTuple):
    """Single swings drawn over a course distribution (:func:`draw_swings`)."""

    start: np.ndarray  # (n, 2) start posture (q1, q2) at rest, in the holding frame [rad]
    bar: np.ndarray  # (n, 2) offset (dx, dz) of the target bar from the holding bar [m]
    first: np.ndarray  # (n,) bool: a course's first swing (from the row's start posture)


def draw_swings(
    spec: CourseSpec,
    lengths: np.ndarray,
    first_starts: np.ndarray,
    seed: int,
    first_fraction: float = FIRST_FRACTION,
    cfg: RobotConfig | None = None,
) -> Swings:
    """n single swings of courses drawn from ``spec`` with ``seed``, swing i by the robot of
    link lengths ``lengths[i]`` (n, 2) [m] (the holding link first).

    A share ``first_fraction`` are a course's first swing: from ``first_starts[i]`` (n, 2)
    [rad] (the row's start posture, perturbed as an episode's start) to a drawn gap.  The
    others are later swings: they start at rest where the catch of a drawn previous gap left
    the robot, that gap's inverse kinematics in the other hand's frame (links swapped) seen
    from this hand (:func:`swapped_frame`), as :func:`brachx.control.plans.course_problems`
    chains them.  Gaps and height steps are uniform over ``spec``'s ranges; ``spec`` is
    checked against ``cfg`` (default: the nominal robot) as :func:`draw_courses` does.
    """
    spec = spec.validate()
    problem = spec_problem(spec, cfg or default_robot())
    if problem:
        raise ConfigError(f"CourseSpec.{'/'.join(problem[0])}: {problem[1]}")
    if not 0.0 <= first_fraction <= 1.0:
        raise ConfigError(f"first_fraction = {first_fraction!r} must be in [0, 1]")
    lengths = np.asarray(lengths, np.float64)
    n = lengths.shape[0]
    keys = jax.random.split(jax.random.key(seed), 5)
    u = lambda key, lo, hi: np.asarray(  # noqa: E731
        jax.random.uniform(key, (n,), jnp.float32, lo, hi), np.float64
    )
    first = u(keys[0], 0.0, 1.0) < first_fraction
    bar = np.stack(
        [u(keys[1], spec.gap_min, spec.gap_max), u(keys[2], spec.step_min, spec.step_max)], 1
    )
    prev = np.stack(
        [u(keys[3], spec.gap_min, spec.gap_max), u(keys[4], spec.step_min, spec.step_max)], 1
    )
    start = np.array(
        [
            first_starts[i]
            if first[i]
            else swapped_frame(reach_posture(lengths[i, 1], lengths[i, 0], *prev[i]))
            for i in range(n)
        ],
        np.float64,
    )
    return Swings(start=start, bar=bar, first=first)
