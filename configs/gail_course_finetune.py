"""DAgger on courses for the policy conditioned on the next bar: ``python train.py
--config=configs/gail_course_finetune.py --workdir=DIR``.

The fine-tune job (configs/gail_finetune.py) on six-handhold courses at 0x and 1x, from
``checkpoints/gail_course``, with the course job's tracking (configs/course.py: feedforward,
compliant hold, the holding wrist's damper and servo, the re-grasp, the release and fold
tilts, the plans' horizons and departure wedge), so that the policy is rolled out and
labelled as the course job evaluates it (docs/courses.md, "The conditioned policy").
"""

from pathlib import Path

import ml_collections

from brachx.jobs.gail_finetune import COURSE_FIELDS
from brachx.utils.configs import load_config

# The course job's tracking fields besides COURSE_FIELDS (configs/course.py).
TRACKING = (
    "feedforward",
    "hold_kp",
    "roll_kd",
    "roll_kp",
    "roll_deadband",
    "secure_offset",
    "regrasp_open",
    "release_tilt_deg",
)


def get_config() -> ml_collections.ConfigDict:
    """Default settings; override with ``--config.<field>=value``."""
    here = Path(__file__).parent
    c = load_config(here / "gail_finetune.py")
    course = load_config(here / "course.py")
    for key in (*TRACKING, *COURSE_FIELDS):
        c[key] = course[key]
    c.gail_checkpoint = "checkpoints/gail_course"
    c.handholds = 6  # handholds per course [-]
    c.scales = "0,1"
    c.episodes = 64  # courses per scale per round [-]
    c.chunk = 64
    c.seed = 5  # robots and courses of round r at scale j: seed + 1000 r + j [-]
    return c
