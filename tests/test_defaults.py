"""Every default is defined once: each job's settings built from its config file equal the
API's defaults, and the values several parts share (perturbation ranges, the swing model of
the plans, controller gains) come from one place."""

from __future__ import annotations

import dataclasses
import inspect

import pytest

from brachx import trajopt
from brachx.control import brachiation as br
from brachx.control import plans
from brachx.datasets import experts, grasp_data
from brachx.envs.brachiation import EnvSpec
from brachx.learn import grasp_net
from brachx.learn.gail import Settings
from brachx.learn.gail.controller import DEFAULT_HANDOVER
from brachx.robot import servo, swing_model
from brachx.robot.perturb import PAPER_RANGES
from brachx.utils.configs import load_config, settings_from
from brachx.utils.paths import CONFIGS_DIR


def _config(name: str):
    return load_config(CONFIGS_DIR / f"{name}.py")


def _fields(cls) -> set[str]:
    return {f.name for f in dataclasses.fields(cls)}


def test_experts_config_is_the_settings_defaults():
    c = _config("experts")
    assert settings_from(experts.ExpertSettings, c) == experts.ExpertSettings()
    assert set(c.keys()) - {"job"} == _fields(experts.ExpertSettings)
    assert experts.ExpertSettings().ranges == PAPER_RANGES


def test_gail_config_is_the_settings_defaults():
    from brachx.jobs.gail import JOB_FIELDS

    c = _config("gail")
    assert Settings.from_config(c) == Settings()
    assert set(c.keys()) == _fields(Settings) | set(JOB_FIELDS)
    assert Settings().ranges == PAPER_RANGES
    assert Settings().swing_time == trajopt.DEFAULT_HORIZON


def test_grasp_config_is_the_settings_defaults():
    from brachx.jobs.grasp import settings_of

    ranges, episode, train = settings_of(_config("grasp"))
    assert ranges == grasp_data.ScenarioRanges()
    assert episode == grasp_data.EpisodeSettings()
    assert train == grasp_net.TrainSettings()
    assert ranges.arm_q_noise_deg == PAPER_RANGES.angle_deg


@pytest.mark.parametrize("name", ["eval", "table1", "gail_finetune", "course"])
def test_full_model_configs_take_the_controller_and_success_test_defaults(name):
    c = _config(name)
    g = br.default_gains()
    assert (c.kp, c.kd) == (float(g.kp), float(g.kd)) == (br.PD_KP, br.PD_KD)
    assert c.hold_time == br.HOLD_TIME and c.trigger_radius == br.TRIGGER_RADIUS
    assert float(g.feedforward) == br.FEEDFORWARD and float(g.hold_kp) == br.HOLD_KP
    assert (float(g.roll_kp), float(g.roll_kd)) == (br.ROLL_KP, br.ROLL_KD)
    # the course job tracks its per-gap plans with its own defaults, written once
    course = name == "course"
    assert c.feedforward == (br.COURSE_FEEDFORWARD if course else br.FEEDFORWARD)
    assert c.hold_kp == (br.COURSE_HOLD_KP if course else br.HOLD_KP)
    roll = (br.COURSE_ROLL_KP, br.COURSE_ROLL_KD) if course else (br.ROLL_KP, br.ROLL_KD)
    assert (c.roll_kp, c.roll_kd) == roll
    assert c.roll_deadband == (br.COURSE_ROLL_DEADBAND if course else br.ROLL_DEADBAND)
    assert float(g.roll_deadband) == br.ROLL_DEADBAND
    assert (c.secure_offset, c.secure_time, c.secure_wait) == (
        br.COURSE_SECURE_OFFSET if course else br.SECURE_OFFSET,
        br.SECURE_TIME,
        br.SECURE_WAIT,
    )
    assert (float(g.secure_offset), float(g.secure_wait)) == (br.SECURE_OFFSET, br.SECURE_WAIT)
    assert c.regrasp_open == (br.COURSE_REGRASP_OPEN if course else br.REGRASP_OPEN)
    assert c.regrasp_tries == br.REGRASP_TRIES
    assert c.trigger_window == br.TRIGGER_WINDOW
    assert float(g.trigger_window) == br.TRIGGER_WINDOW
    assert (float(g.regrasp_open), float(g.regrasp_tries)) == (br.REGRASP_OPEN, br.REGRASP_TRIES)
    assert c.release_tilt_deg == (br.COURSE_RELEASE_TILT_DEG if course else servo.RELEASE_TILT_DEG)
    # the fine-tune reads the course job's fold tilt (and plans) on courses only
    on_courses = name in ("course", "gail_finetune")
    assert c.get("fold_tilt_deg") == (br.COURSE_FOLD_TILT_DEG if on_courses else None)
    for field in ("check_time", "fall_distance", "max_slip", "max_slip_roll"):
        assert c[field] == getattr(EnvSpec(), field), field
    assert c.plan_model == swing_model.DEFAULT_HAND_B
    assert c.gail_handover == DEFAULT_HANDOVER
    if course:  # the course plans' horizons and departure wedge, written once
        from brachx import trajopt
        from brachx.control import plans

        assert tuple(float(v) for v in c.plan_horizons.split(",")) == plans.COURSE_HORIZONS
        dep = (c.departure_time, c.departure_margin, c.departure_slope)
        assert dep == trajopt.departure_side("servo")


def test_derived_configs_keep_the_eval_fields_they_do_not_set():
    base = _config("eval")
    for name, own in (
        ("table1", {"job", "controllers", "scales", "recovery_scales", "swings"}),
        (
            "gail_finetune",
            {"job", "controllers", "gail_checkpoint", "scales", "episodes", "swings", "seed"},
        ),
    ):
        c = _config(name)
        for key in base.keys():
            if key not in own:
                assert c[key] == base[key], (name, key)


def test_one_default_swing_model_for_every_plan():
    """The swinging hand of the swing model defaults to the full model's everywhere."""
    want = swing_model.DEFAULT_HAND_B
    for fn in (
        swing_model.build_swing_model,
        swing_model.derive_swing_spec,
        swing_model.params_for,
        trajopt.swing_problem,
        plans.plan_references,
    ):
        assert inspect.signature(fn).parameters["hand_b"].default == want, fn.__name__
    assert experts.ExpertSettings().hand_b == want


def test_course_finetune_config_rolls_out_as_the_course_job():
    """The course fine-tune's every field that the course job also has is the course job's
    (tracking, plans, tilts), but for the sizes, seeds and policy of its own rounds."""
    ft, course = _config("gail_course_finetune"), _config("course")
    own = {
        "job",
        "controllers",
        "scales",
        "episodes",
        "chunk",
        "seed",
        "handholds",
        "gail_checkpoint",
    }
    shared = (set(ft.keys()) & set(course.keys())) - own
    assert {"fold_tilt_deg", "roll_kp", "regrasp_open", "plan_horizons"} <= shared
    assert {k: ft[k] for k in shared} == {k: course[k] for k in shared}
    assert ft.fold_tilt_deg == br.COURSE_FOLD_TILT_DEG != _config("gail_finetune").release_tilt_deg
