"""Bad input to train.py and brachx.replay: one line on stderr, non-zero exit, nothing written."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from brachx.utils.configs import load_config_module
from brachx.utils.errors import InputError

REPO = Path(__file__).resolve().parents[2]
CKPT = REPO / "checkpoints" / "grasp_net"
GRASP_CONFIG = REPO / "configs" / "grasp.py"


def _run(args, timeout=300, env=None):
    return subprocess.run(
        [sys.executable, *args], capture_output=True, text=True, timeout=timeout, cwd=REPO, env=env
    )


def _one_line(out) -> str:
    err = out.stderr.strip()
    assert err and "\n" not in err, f"expected one line on stderr, got:\n{out.stderr[-2000:]}"
    assert "Traceback" not in err
    # the command's first lines are its own: mujoco.mjx's Warp import messages are silenced
    assert "Failed to import" not in out.stdout, out.stdout[:500]
    return err


@pytest.mark.parametrize(
    "extra, words",
    [
        (["--config.num_expertz=3"], ["unknown config field 'num_expertz'", "num_experts"]),
        (["--config.num_experts=abc"], ["--config.num_experts=abc", "int"]),
        (["--config.num_experts=0"], ["config.num_experts=0", ">= 1"]),
        (["--sweep=num_nodes=11,2"], ["sweep run num_nodes=2", "config.num_nodes=2"]),
    ],
)
def test_train_py_rejects_bad_input(tmp_path, extra, words):
    workdir = tmp_path / "run"
    out = _run(["train.py", "--config=configs/experts.py", f"--workdir={workdir}", *extra])
    err = _one_line(out)
    assert out.returncode == 2 and err.startswith("train.py: ")
    for w in words:
        assert w in err, err
    assert not workdir.exists()


def _parse(argv, config="configs/experts.py"):
    """train.py's flag parsing in-process on fresh FlagValues: (exit code, None) or (0, config)."""
    from absl import flags
    from ml_collections import config_flags

    from brachx.app import cli

    args = ["train.py", f"--config={config}", *argv]
    fv = flags.FlagValues()
    holder = config_flags.DEFINE_config_file(
        "config", None, "", flag_values=fv, lock_config=True, sys_argv=args
    )
    flags.DEFINE_string("workdir", None, "", flag_values=fv)
    flags.DEFINE_string("sweep", "", "", flag_values=fv)
    flags.mark_flag_as_required("workdir", flag_values=fv)
    try:
        cli.absl_flags_parser("train.py", flag_values=fv)(args)
    except SystemExit as e:
        return e.code, None
    return 0, cli.loaded_config(holder, config)


@pytest.mark.parametrize(
    "argv, words",
    [
        (["--workdir=w", "--config.num_experts=1.5"], ["--config.num_experts=1.5"]),
        (["--workdir=w", "--config.warm_start=maybe"], ["--config.warm_start=maybe"]),
        (["--workdir=w", "--config.mass_ranje=0.1"], ["'mass_ranje'", "did you mean 'mass_range'"]),
        (["--workdir=w", "--config.num_experts.x=1"], ["num_experts"]),
        (["--workdir=w", "--nosuchflag=1"], ["nosuchflag"]),
        (["--config.seed=1"], ["--workdir"]),
    ],
)
def test_flag_errors_are_one_line(capsys, argv, words):
    code, _ = _parse(argv)
    err = capsys.readouterr().err.strip()
    assert code == 2 and err.startswith("train.py: ") and "\n" not in err
    for w in words:
        assert w in err, err


@pytest.mark.parametrize(
    "config, override, words",
    [
        ("experts", "horizon=-0.5", ["config.horizon=-0.5", "> 0"]),
        ("experts", "mass_range=1.5", ["config.mass_range=1.5", "< 1"]),
        ("experts", "horizon=nan", ["config.horizon=nan", "finite"]),
        ("grasp", "hidden=(1.5,2)", ["config.hidden=(1.5, 2)", "integers"]),
        ("grasp", "hidden=()", ["config.hidden=()"]),
        ("grasp", "bar_radius_min=0.05", ["bar_radius_min=0.05", "bar_radius_max=0.03"]),
        ("grasp", "epochs=0", ["config.epochs=0"]),
        ("grasp", "settle_time=2.0", ["settle_time=2.0", "hold_time"]),
    ],
)
def test_out_of_range_values_are_rejected(config, override, words):
    from brachx.app import cli

    code, c = _parse(["--workdir=w", f"--config.{override}"], f"configs/{config}.py")
    assert code == 0
    with pytest.raises(InputError) as e:
        cli.validate(c)
    assert "\n" not in str(e.value)
    for w in words:
        assert w in str(e.value), str(e.value)


def test_train_rejects_unknown_job_and_missing_config_file(tmp_path, capsys):
    import ml_collections

    from brachx.app import cli

    c = ml_collections.ConfigDict({"job": "nosuch", "seed": 0})
    assert cli.train(c, tmp_path / "w") == 2
    assert "unknown job 'nosuch'" in capsys.readouterr().err
    with pytest.raises(InputError, match="configs/nosuch.py"):
        load_config_module("configs/nosuch.py")
    assert not (tmp_path / "w").exists()


def test_train_rejects_a_missing_input_checkpoint(tmp_path):
    # Fields named *_checkpoint are input checkpoints: they must exist before the job starts.
    config = tmp_path / "with_ckpt.py"
    config.write_text(
        "import importlib.util\n"
        f"spec = importlib.util.spec_from_file_location('g', {str(GRASP_CONFIG)!r})\n"
        "base = importlib.util.module_from_spec(spec)\n"
        "spec.loader.exec_module(base)\n\n\n"
        "def get_config():\n"
        "    c = base.get_config()\n"
        "    c.init_checkpoint = ''  # warm start from this grasp-net checkpoint ('' = none)\n"
        "    return c\n"
    )
    workdir = tmp_path / "run"
    missing = tmp_path / "no_such_ckpt"
    out = _run(
        [
            "train.py",
            f"--config={config}",
            f"--workdir={workdir}",
            f"--config.init_checkpoint={missing}",
        ]
    )
    err = _one_line(out)
    assert out.returncode == 2 and "config.init_checkpoint" in err and "no checkpoint" in err
    assert not workdir.exists()


def test_replay_rejects_missing_and_incompatible_checkpoints(tmp_path, capsys):
    from brachx.app import replay

    out_dir = tmp_path / "replay"
    code = replay.main(
        [f"--out={out_dir}", "--grasp=regressor", f"--grasp-checkpoint={tmp_path}/x"]
    )
    assert code == 2 and "no grasp-net checkpoint" in capsys.readouterr().err
    bad = tmp_path / "bad_ckpt"
    shutil.copytree(CKPT, bad)
    meta = json.loads((bad / "meta.json").read_text())
    meta["hidden"] = [32, 32]  # the stored weights are 64-64
    (bad / "meta.json").write_text(json.dumps(meta))
    code = replay.main([f"--out={out_dir}", "--grasp=regressor", f"--grasp-checkpoint={bad}"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and "incompatible grasp-net checkpoint" in err and "\n" not in err
    for args, word in [
        (["--seconds=-1"], "--seconds"),
        (["--fps=0"], "--fps"),
        (["--width=8"], "--width"),
        ([f"--grasp-checkpoint={CKPT}"], "--grasp regressor"),
    ]:
        assert replay.main([f"--out={out_dir}", *args]) == 2
        assert word in capsys.readouterr().err
    assert not out_dir.exists()


def test_regressor_trained_for_another_torque_limit_is_refused(tmp_path, cfg):
    from brachx.learn import grasp_net

    other = tmp_path / "ckpt"
    shutil.copytree(CKPT, other)
    meta = json.loads((other / "meta.json").read_text())
    meta["torque_limit"] = 2.5
    (other / "meta.json").write_text(json.dumps(meta))
    with pytest.raises(grasp_net.CheckpointError, match="finger torque limit of 2.5 N m"):
        grasp_net.grasp_controller("regressor", cfg.finger_torque_limit, other)


def test_replay_without_gl_writes_the_plots_and_fails_the_video(tmp_path, capsys, monkeypatch):
    from brachx.app import render, replay

    def no_gl():
        raise render.RenderError("no OpenGL backend for offscreen rendering (test); run setup.sh")

    monkeypatch.setattr(render, "gl_backend", no_gl)
    out_dir = tmp_path / "replay"
    code = replay.main([f"--out={out_dir}", "--seconds=0.2"])
    err = capsys.readouterr().err.strip()
    assert code == 3 and "no video" in err and "setup.sh" in err and "\n" not in err
    assert sorted(p.name for p in out_dir.iterdir()) == ["joints.png", "replay.json", "trail.png"]


@pytest.mark.parametrize(
    "field, value, words",
    [
        ("kp", float("nan"), "config.kp=nan: must be finite and >= 0"),
        ("kd", float("-inf"), "config.kd=-inf: must be finite and >= 0"),
        ("trigger_radius", float("nan"), "config.trigger_radius=nan"),
        ("hold_time", float("inf"), "config.hold_time=inf: must be finite and > 0"),
        ("max_slip", -1.0, "config.max_slip=-1.0: must be > 0"),
        ("check_time", 0.0, "config.check_time=0.0: must be > 0"),
    ],
)
def test_eval_gains_and_success_test_must_be_finite_and_in_range(field, value, words):
    from brachx.jobs import eval as eval_job
    from brachx.utils.configs import load_config

    c = load_config(REPO / "configs" / "eval.py")
    setattr(c, field, value)
    with pytest.raises(InputError) as err:
        eval_job.validate(c)
    assert words in str(err.value) and "\n" not in str(err.value)


def test_eval_py_refuses_a_nan_gain_before_running(tmp_path):
    workdir = tmp_path / "run"
    out = _run(["eval.py", "--config=configs/eval.py", f"--workdir={workdir}", "--config.kp=nan"])
    err = _one_line(out)
    assert out.returncode == 2 and "config.kp=nan" in err, err
    assert not workdir.exists()


@pytest.mark.parametrize(
    "workdir, words",
    [("/proc/nope/run", "cannot write in '/proc'"), ("{file}/run", "is not a directory")],
)
def test_an_unwritable_output_is_refused_before_the_job_starts(
    tmp_path, monkeypatch, capsys, workdir, words
):
    """An output that cannot be written (the workdir, a ``*_dir`` field) is bad input: one
    line and exit 2 before the job runs, not a failure after its work (the grasp job trained
    for 90 s before finding that it could not write its checkpoint)."""
    from brachx.app import cli
    from brachx.jobs import grasp as grasp_job
    from brachx.utils.configs import load_config

    def never(*_):
        raise AssertionError("the job started")

    monkeypatch.setattr(grasp_job, "run", never)
    (tmp_path / "file").write_text("")
    out = workdir.format(file=tmp_path / "file")
    c = load_config(GRASP_CONFIG)
    assert cli.train(c, out) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and f"--workdir {out!r}" in err and words in err, err
    c.checkpoint_dir = out
    assert cli.train(c, tmp_path / "run") == 2
    err = capsys.readouterr().err.strip()
    assert f"config.checkpoint_dir={out!r}" in err and words in err, err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file"]  # the probe left nothing
