"""The course job at tiny size: PD planned per swing on two random courses of two handholds,
the per-episode bars the environment reads, the course metrics, resume and bad courses."""

from __future__ import annotations

import json

import jax
import numpy as np
import pytest

from brachx.app import cli
from brachx.control import brachiation as br
from brachx.envs import brachiation as E
from brachx.eval import courses as course_eval
from brachx.jobs import course as course_job
from brachx.jobs import eval as eval_job
from brachx.robot.batch import take
from brachx.utils.checks import ConflictError
from brachx.utils.configs import load_config
from brachx.utils.paths import CHECKPOINTS_DIR, CONFIGS_DIR

# Seeds not used by the course evaluation in docs/courses.md (robots 101, courses 202).
SEED, COURSE_SEED, EPISODES, HANDHOLDS = 5, 6, 2, 2


def _config():
    c = load_config(CONFIGS_DIR / "course.py")
    c.controllers, c.scales, c.episodes, c.chunk = "pd", "0", EPISODES, EPISODES
    c.handholds, c.seed, c.course_seed = HANDHOLDS, SEED, COURSE_SEED
    return c


@pytest.fixture(scope="module")
def job(tmp_path_factory):
    out = tmp_path_factory.mktemp("course")
    return course_job.run(_config(), out), out


def test_each_episode_brachiates_on_its_own_course(job):
    doc, out = job
    s = doc["results"]["pd"]["0"]
    assert s["courses"] == EPISODES and s["handholds"] == HANDHOLDS
    assert s["plans"] == EPISODES * HANDHOLDS and s["plans_converged"] == s["plans"]
    # completion is the share of episodes whose every swing succeeded
    per = eval_job.cell_store(_config(), out).get("pd_robots_0x")["per_episode"]
    ok = np.array(per["success"], bool)
    assert ok.shape == (EPISODES, HANDHOLDS)
    assert s["course_completion"][0] == pytest.approx(ok.all(axis=1).mean())
    first = [int(np.argmin(r)) if not r.all() else HANDHOLDS for r in ok]
    assert s["handholds_before_failure_hist"] == np.bincount(first, minlength=3).tolist()
    assert len(s["success_by_gap"]) == course_eval.BINS == len(s["success_by_step"])
    if ok.all(axis=1).any():  # a completed course has a speed and a cost of transport
        assert 0.2 < s["bars_per_s"][0] < 1.0 and s["cost_of_transport"][0] > 0
    for f in ("metrics.json", "table.md", "success_by_gap.png", "success_by_step.png"):
        assert (out / f).stat().st_size > 0
    assert "| pd | 0 |" in (out / "table.md").read_text()


def test_a_restarted_run_reads_its_finished_cell(job, capsys):
    doc, out = job
    again = course_job.run(_config(), out)
    assert "1 of 1 cells done before" in capsys.readouterr().out
    strip = lambda d: {k: v for k, v in d["results"]["pd"]["0"].items() if k != "timings"}  # noqa: E731
    assert strip(again) == strip(doc)


def test_the_environment_reads_each_episodes_bars_from_its_model():
    c = _config()
    runner = course_eval.CourseRunner(c)
    bars = course_eval.courses_of(c)
    cell = runner.setup.course_cell(bars, 0.0, SEED)
    for i in range(EPISODES):
        mx = take(cell.mx, cell.axes, i)
        s = cell.env.reset(jax.random.key(0), E.EnvParams(mx, cell.q0[i]), runner.gains)
        # bar 0 is seated in hand B; every other bar is where the course has it
        np.testing.assert_allclose(np.asarray(s.bars)[1:], bars[i, 1:], atol=1e-6)
        assert int(s.ctrl.target_bar) == 2 and int(s.holder_bar) == 1
        assert s.ctrl.phase == br.SWING


def test_an_explicit_course_with_a_bad_bar_is_refused_naming_it(tmp_path, capsys):
    path = tmp_path / "c.json"
    path.write_text(json.dumps({"bars": [[-0.42, 1.6], [0, 1.6], [0.4, 1.6], [0.41, 1.6]]}))
    c = _config()
    c.course = str(path)
    code = cli.train(c, tmp_path / "w")
    err = capsys.readouterr().err.strip()
    assert code == 2 and "\n" not in err, err
    assert "bar 3 at (0.4100, 1.6000) m overlaps bar 2" in err and str(path) in err
    assert not (tmp_path / "w").exists()
    path.write_text(json.dumps({"bars": [[-0.42, 1.6], [0, 1.6], [0.4, 1.6]]}))
    code = cli.train(c, tmp_path / "w")
    err = capsys.readouterr().err.strip()
    assert code == 2 and "has 3 bars; config.handholds=2 needs 4" in err, err


@pytest.mark.parametrize(
    "over, words",
    [
        (dict(secure_offset=0.0), "config.secure_offset=0.0: a re-grasp needs the secure handover"),
        (dict(secure_offset=0.01, controllers="pd,gail"), "config.controllers='pd,gail'"),
        (dict(regrasp_open=float("nan"), secure_offset=0.01), "config.regrasp_open=nan"),
        (dict(regrasp_tries=-1, secure_offset=0.01), "config.regrasp_tries=-1"),
    ],
)
def test_a_regrasp_without_the_secure_handover_or_with_gail_is_refused(
    tmp_path, capsys, over, words
):
    c = _config()
    c.regrasp_open = 0.1
    c.update(over)
    code = cli.train(c, tmp_path / "w")
    err = capsys.readouterr().err.strip()
    assert code == 2 and "\n" not in err and words in err, err
    assert not (tmp_path / "w").exists()


def test_a_policy_conditioned_on_the_next_bar_may_regrasp():
    """It knows each swing's final pose from the bar, so the check passes it; the row
    policy beside it is still refused."""
    cond = f"gail@{CHECKPOINTS_DIR / 'gail_course'}"
    c = _config()
    c.update(regrasp_open=0.1, secure_offset=0.01, controllers=f"pd,{cond}")
    course_job.validate(c)
    c.controllers = f"{cond},gail"
    with pytest.raises(ConflictError, match="a re-grasp holds the elbow on a plan's final pose"):
        course_job.validate(c)


@pytest.mark.parametrize(
    "over, words",
    [
        (dict(plan_horizons="0.8,-1"), "config.plan_horizons"),
        (dict(plan_horizons="0.8,x"), "config.plan_horizons"),
        (dict(departure_time=float("nan")), "config.departure_time=nan"),
        (dict(departure_slope=-0.5), "config.departure_slope=-0.5"),
        (
            dict(plan_horizons="0.8,0.4", departure_time=0.15),
            "config.plan_horizons='0.8,0.4', config.departure_time=0.15: a 0.4 s plan",
        ),
    ],
)
def test_bad_plan_horizons_or_departure_wedges_are_refused(tmp_path, capsys, over, words):
    c = _config()
    c.update(over)
    code = cli.train(c, tmp_path / "w")
    err = capsys.readouterr().err.strip()
    assert code == 2 and "\n" not in err and words in err, err
    assert not (tmp_path / "w").exists()


def test_a_course_episode_replays_in_mjx_and_in_mujoco_c(job, tmp_path, capsys, monkeypatch):
    """The replay tool rebuilds episode 0 of the course cell (its course, robot and per-swing
    plans), reproduces the recorded outcome in MJX, runs it in MuJoCo C, and plots every
    swing against its own plan; ``--compare-c`` runs the first episodes in C alone."""
    from brachx.app import replay_episode

    _, out = job
    (out / "config.json").write_text(json.dumps(_config().to_dict()))
    code = replay_episode.main(
        ["--run", str(out), "--cell", "pd_robots_0x", "--episode", "0", "--out",
         str(tmp_path / "r"), "--no-video"]
    )  # fmt: skip
    assert code == 0, capsys.readouterr().err
    doc = json.loads((tmp_path / "r" / "replay.json").read_text())
    assert doc["swings"] == HANDHOLDS and doc["plan_converged"]
    assert doc["agree"]["mjx_recorded"], doc  # the same program, the same outcome
    for sim in ("mjx", "c"):
        assert (tmp_path / "r" / sim / "joints.png").stat().st_size > 0
        assert (tmp_path / "r" / sim / "trail.png").stat().st_size > 0
    # --compare-c at the model's budget, then at MuJoCo's own (a converged reference): the
    # C recordings of both kept, to compare their trajectories
    from brachx.eval import episode as episode_lib

    recordings = {}
    run_c = episode_lib.run_c

    def recording_run_c(ep, until_done=False, solver=None):
        o, rec, tc = run_c(ep, until_done=until_done, solver=solver)
        recordings[solver] = (ep, rec)
        return o, rec, tc

    monkeypatch.setattr(episode_lib, "run_c", recording_run_c)
    code = replay_episode.main(
        ["--run", str(out), "--cell", "pd_robots_0x", "--compare-c", "1", "--out",
         str(tmp_path / "c")]
    )  # fmt: skip
    assert code == 0, capsys.readouterr().err
    cmp = json.loads((tmp_path / "c" / "compare_c.json").read_text())
    assert cmp["episodes"] == 1
    assert cmp["rows"][0]["c"]["success"] == doc["c"]["success"]  # C is deterministic
    assert cmp["completion_c"][0] == float(all(doc["c"]["success"]))
    assert cmp["c_solver"] == {"iterations": 4, "ls_iterations": 8, "model_budget": True}
    code = replay_episode.main(
        ["--run", str(out), "--cell", "pd_robots_0x", "--compare-c", "1", "--c-solver",
         "mujoco", "--out", str(tmp_path / "c100")]
    )  # fmt: skip
    assert code == 0, capsys.readouterr().err
    cmp = json.loads((tmp_path / "c100" / "compare_c.json").read_text())
    assert cmp["c_solver"] == {"iterations": 100, "ls_iterations": 50, "model_budget": False}
    assert episode_lib.C_DEFAULT_SOLVER == (100, 50)
    (_, r4), (ep, r100) = recordings[None], recordings[episode_lib.C_DEFAULT_SOLVER]
    n = min(len(r4.qpos), len(r100.qpos))
    assert np.abs(r4.qpos[:n] - r100.qpos[:n]).max() > 1e-6  # another trajectory
    # and the episode it ran keeps its model's own budget (C ran on a copy)
    assert (ep.m.opt.iterations, ep.m.opt.ls_iterations) == (4, 8)
    # the budget goes with --compare-c only; bad values are argparse's one line, exit 2
    capsys.readouterr()
    bad = ["--run", str(out), "--cell", "pd_robots_0x", "--out", str(tmp_path / "x")]
    assert replay_episode.main([*bad, "--episode", "0", "--c-solver", "mujoco"]) == 2
    assert "--c-solver=mujoco goes with --compare-c" in capsys.readouterr().err
    assert replay_episode.main([*bad, "--compare-c", "1", "--c-solver", "fast"]) == 2
    assert not (tmp_path / "x").exists()
