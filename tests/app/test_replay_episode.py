"""``python -m brachx.replay --run``: an episode of a tiny eval run replayed in MJX and in
MuJoCo C, and the bad-input cases (one line on stderr, exit 2, nothing written).

The eval run (nominal-plan PD, 2 episodes of 1 swing in one chunk) and the replay compile
one MJX rollout each; the bad-input cases fail before anything is built.
"""

from __future__ import annotations

import contextlib
import io
import json

import pytest

from brachx.app import cli, replay_episode
from brachx.utils.configs import load_config
from brachx.utils.paths import CHECKPOINTS_DIR, CONFIGS_DIR

CELL = "pd_nominal_robots_1x"
SEED = 11  # not the evaluation's (0) nor another test's


def _main(args) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = replay_episode.main([str(a) for a in args])
    return code, out.getvalue(), err.getvalue()


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    c = load_config(CONFIGS_DIR / "eval.py")
    c.controllers, c.scales, c.episodes, c.chunk, c.swings, c.seed = (
        "pd_nominal",
        "1",
        2,
        2,
        1,
        SEED,
    )
    c.grasp, c.grasp_checkpoint = "regressor", str(CHECKPOINTS_DIR / "grasp_net")
    work = tmp_path_factory.mktemp("eval")
    cli.run_one(c, work)  # config.json, cells/, metrics.json as eval.py writes them
    return work


@pytest.fixture(scope="module")
def replayed(run_dir, tmp_path_factory):
    out = tmp_path_factory.mktemp("replay") / "ep1"
    code, printed, err = _main(
        ["--run", run_dir, "--cell", CELL, "--episode", 1, "--out", out, "--no-video"]
    )
    assert code == 0, err
    return out, printed, json.loads((out / "replay.json").read_text())


def test_replay_writes_both_simulators_outputs(replayed):
    out, printed, doc = replayed
    for sim in ("mjx", "c"):
        for name in ("joints.png", "trail.png"):
            png = (out / sim / name).read_bytes()
            assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000, (sim, name)
        assert not (out / sim / "episode.mp4").exists()
    assert doc["cell"] == CELL and doc["episode"] == 1 and doc["controller"] == "pd_nominal"
    assert doc["scale"] == 1.0 and not doc["angles_only"] and len(doc["q0_rad"]) == 2
    assert doc["robot"]["link_length1"] != 0.30  # a perturbed robot
    assert doc["mjx"]["steps"] > 1000 and doc["c"]["steps"] > 0
    lines = printed.splitlines()
    assert lines[0].startswith(f"brachx.replay: {CELL} episode 1 (pd_nominal, 1x")
    assert [line.split(":")[0].strip() for line in lines[1:5]] == [
        "recorded", "MJX", "MuJoCo C", "verdict",
    ]  # fmt: skip


def test_mjx_reproduces_the_recorded_outcome(run_dir, replayed):
    _, printed, doc = replayed
    cell = json.loads((run_dir / "cells" / f"{CELL}.json").read_text())
    per = cell["per_episode"]
    recorded = {k: per[k][1] for k in ("success", "cause", "fault")}
    assert doc["recorded"] == recorded
    mjx = {k: doc["mjx"][k] for k in recorded}
    assert mjx == recorded, doc  # the same episode, alone in its batch
    assert doc["agree"]["mjx_recorded"] and "MJX reproduces the recorded" in printed


def test_c_outcome_and_its_agreement_flag_are_consistent(replayed):
    _, printed, doc = replayed
    c, mjx = doc["c"], doc["mjx"]
    assert len(c["success"]) == len(c["cause"]) == 1 and isinstance(c["fault"], bool)
    pairs = zip(c["success"], c["cause"], strict=True)
    assert all(s == (k == "ok") for s, k in pairs)
    assert doc["agree"]["c_mjx"] == (c["success"] == mjx["success"])
    assert doc["agree"]["c_recorded"] == (c["success"] == doc["recorded"]["success"])
    assert doc["same_cause"]["c_mjx"] == (c["cause"] == mjx["cause"])
    word = "agrees" if doc["agree"]["c_mjx"] else "DISAGREES"
    assert f"MuJoCo C {word} with MJX" in printed
    if c["success"][0]:
        # the recording runs the step budget, which covers the hold check after the
        # release; the next swing (0.8 s) may begin its hold within it
        assert c["holds_reached"] in (1, 2)


@pytest.mark.parametrize(
    "args, message",
    [
        (["--cell", CELL, "--episode", 2], "--episode 2 is out of range"),
        (["--cell", CELL, "--episode", -1], "--episode -1 is out of range"),
        (["--cell", "gail_robots_1x", "--episode", 0], "no cell 'gail_robots_1x'"),
        (["--controller", "pd", "--scale", 1, "--episode", 0], "no cell 'pd_robots_1x'"),
        (["--cell", CELL], "--run needs --episode"),
        (["--controller", "pd_nominal", "--episode", 0], "--controller needs --scale"),
        (["--cell", CELL, "--scale", 1, "--episode", 0], "--scale and --angles-only go with"),
    ],
)
def test_bad_episode_input_is_one_line_and_writes_nothing(run_dir, tmp_path, args, message):
    out = tmp_path / "out"
    code, printed, err = _main(["--run", run_dir, *args, "--out", out, "--no-video"])
    assert code == 2 and message in err and err.count("\n") == 1, err
    assert not out.exists() and printed == ""


def test_bad_run_dirs_are_rejected(run_dir, tmp_path):
    out = tmp_path / "out"
    code, _, err = _main(
        ["--run", tmp_path / "nosuch", "--cell", CELL, "--episode", 0, "--out", out]
    )
    assert code == 2 and "no evaluation run at" in err
    empty = tmp_path / "empty"
    empty.mkdir()
    (empty / "config.json").write_text((run_dir / "config.json").read_text())
    code, _, err = _main(["--run", empty, "--cell", CELL, "--episode", 0, "--out", out])
    assert code == 2 and "has no finished cells" in err, err
    assert not out.exists() and sorted(p.name for p in empty.iterdir()) == ["config.json"]
