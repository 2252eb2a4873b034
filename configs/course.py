"""Bar courses on the full model: ``python eval.py --config=configs/course.py --workdir=DIR``.

Every episode brachiates along its own course of ``handholds`` bars, gaps and height steps
drawn uniformly from the ranges below (brachx/jobs/course.py, docs/courses.md).  The
success-test and checkpoint fields are the eval job's (configs/eval.py), so their defaults
are written once; the tracking of the per-gap plans has its own (feedforward, compliant hold,
damped holding wrist with a stiff servo beyond its dead band, re-grasp of an unseated grip,
a 45 deg release tilt and 90 deg for the swings that fold:
``brachx.control.brachiation.COURSE_*``).
"""

from pathlib import Path

import ml_collections

from brachx import trajopt
from brachx.control import brachiation as br
from brachx.control import plans
from brachx.robot.course import CourseSpec
from brachx.utils.configs import load_config


def get_config() -> ml_collections.ConfigDict:
    """Default settings of the ``course`` job; override with ``--config.<field>=value``."""
    c = load_config(Path(__file__).with_name("eval.py"))
    del c.swings, c.bar_count  # a course has its handholds and its own bars
    c.job = "course"
    # tracking of the per-gap plans: feedforward, compliant hold, damped holding wrist
    c.feedforward = br.COURSE_FEEDFORWARD  # x the plan's elbow torque added to Eq. (7) [-]
    c.hold_kp = br.COURSE_HOLD_KP  # elbow stiffness while both hands hold [N m / rad]
    c.roll_kd = br.COURSE_ROLL_KD  # holding-hand roll damping [N m s / rad]
    # ... and its stiffness on the roll beyond the dead band [N m / rad, rad]
    c.roll_kp, c.roll_deadband = br.COURSE_ROLL_KP, br.COURSE_ROLL_DEADBAND
    # re-grasp of a new grip that is not seated (within secure_offset of its bar axis) by the
    # end of the hold; 0 s turns it off (needed for gail controllers) [m, s]
    c.secure_offset = br.COURSE_SECURE_OFFSET
    c.regrasp_open = br.COURSE_REGRASP_OPEN
    # the released hand's forward tilt early in a swing [deg]
    c.release_tilt_deg = br.COURSE_RELEASE_TILT_DEG
    # ... and that of the swings that fold, a short gap after a long one (plans.folds) [deg]
    c.fold_tilt_deg = br.COURSE_FOLD_TILT_DEG
    # ... and their old hand opens this long before the swing starts (0: at once) [s]
    c.fold_release_s = br.COURSE_FOLD_RELEASE
    # PD plans: the horizons tried in turn (each swing gets the first at which its plan
    # converges) [s], and the departure wedge of the released hand [s, m, -]
    c.plan_horizons = ",".join(f"{h:g}" for h in plans.COURSE_HORIZONS)
    c.departure_time, c.departure_margin, c.departure_slope = trajopt.departure_side("servo")
    c.controllers = "pd"  # comma-separated: pd (planned per swing), gail, gail@DIR
    c.scales = "0,1"  # robot perturbation sizes, x the paper's ranges [-]
    c.episodes = 128  # courses per cell (one episode each) [-]
    c.handholds = CourseSpec.handholds  # bars to catch per course [-]
    c.course_seed = 0  # PRNG seed of the courses (the same courses for every controller)
    c.gap_min = CourseSpec.gap_min  # horizontal distance to the next bar [m]
    c.gap_max = CourseSpec.gap_max  # [m]
    c.step_min = CourseSpec.step_min  # height of the next bar above the current one [m]
    c.step_max = CourseSpec.step_max  # [m]
    c.course = ""  # a JSON file {"bars": [[x, z], ...]} [m]: every episode on that course
    return c
