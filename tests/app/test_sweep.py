"""Sweep strings, products, summaries, and the train.py sweep path (a toy job in-process)."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
import types
from pathlib import Path

import ml_collections
import numpy as np
import pytest

from brachx.app import cli, sweep
from brachx.utils.checks import check


def _config() -> ml_collections.ConfigDict:
    c = ml_collections.ConfigDict()
    c.job = "toy"
    c.seed = 0
    c.flag = True
    c.name = "a"
    c.hidden = (64, 64)
    c.gail = ml_collections.ConfigDict({"lr": 1e-3, "steps": 10})
    c.lock()
    return c


def test_parse_types_values_against_the_config():
    axes = sweep.parse("seed=0,1,2 gail.lr=3e-4,1e-3 flag=false hidden=(32,32),(8,)", _config())
    assert axes == [
        sweep.Axis("seed", (0, 1, 2)),
        sweep.Axis("gail.lr", (3e-4, 1e-3)),
        sweep.Axis("flag", (False,)),
        sweep.Axis("hidden", ((32, 32), (8,))),
    ]
    assert sweep.parse("gail.lr=1", _config())[0].values == (1.0,)  # int literal for a float


@pytest.mark.parametrize(
    "spec, words",
    [
        ("seed=0.5", ["seed=0.5", "int"]),
        ("gail.lr=fast", ["gail.lr=fast", "float"]),
        ("flag=maybe", ["flag=maybe", "bool"]),
        ("hidden=3", ["hidden=3", "tuple"]),
        ("hidden=(1.5,2)", ["hidden", "tuple of int"]),
        ("sede=1", ["unknown config field 'sede'", "seed"]),
        ("gail.lrr=1", ["unknown config field 'gail.lrr'", "lr"]),
        ("gail=1", ["'gail' is a group"]),
        ("seed.x=1", ["'seed' is not a group"]),
        ("seed=", ["empty value"]),
        ("seed", ["expected key=v1,v2"]),
        ("seed=1 seed=2", ["given twice"]),
        ("   ", ["empty sweep"]),
    ],
)
def test_parse_errors_are_one_line_and_name_the_problem(spec, words):
    with pytest.raises(sweep.SweepError) as e:
        sweep.parse(spec, _config())
    msg = str(e.value)
    assert "\n" not in msg
    for w in words:
        assert w in msg


def test_product_names_and_apply():
    base = _config()
    runs = sweep.plan(base, "seed=0,1 gail.lr=3e-4,1e-3")
    names = [sweep.run_name(o) for o, _ in runs]
    assert names == [
        "seed=0,gail.lr=0.0003",
        "seed=0,gail.lr=0.001",
        "seed=1,gail.lr=0.0003",
        "seed=1,gail.lr=0.001",
    ]
    assert [(c.seed, c.gail.lr) for _, c in runs] == [(0, 3e-4), (0, 1e-3), (1, 3e-4), (1, 1e-3)]
    assert base.seed == 0 and base.gail.lr == 1e-3  # the base config is untouched
    assert sweep.run_name({"hidden": (32, 32), "name": "a/b c"}) == "hidden=32-32,name=a_b_c"
    assert sweep.split_top_level("(1,2),'a,b',3") == ["(1,2)", "'a,b'", "3"]


def test_run_sweep_writes_summaries(tmp_path):
    runs = sweep.plan(_config(), "seed=0,1,2")

    def run(config, run_dir):
        run_dir.mkdir(parents=True)
        if config.seed == 1:
            raise ValueError("seed 1\nis bad")
        if config.seed == 2:  # metrics from the file when the callback returns None
            (run_dir / "metrics.json").write_text(json.dumps({"loss": 0.5, "eval": {"ok": 1}}))
            return None
        return {"loss": 0.25, "curve": [1, 2, 3]}

    results = sweep.run_sweep(
        runs, tmp_path, run, spec="seed=0,1,2", errors=(ValueError,), log=lambda s: None
    )
    assert [r.status for r in results] == ["ok", "failed: seed 1 is bad", "ok"]
    assert results[2].metrics == {"loss": 0.5, "eval/ok": 1}
    rows = list(csv.DictReader((tmp_path / "summary.csv").open()))
    assert [r["run"] for r in rows] == ["seed=0", "seed=1", "seed=2"]
    assert rows[0]["loss"] == "0.25" and rows[1]["loss"] == "" and rows[2]["eval/ok"] == "1"
    assert "curve" not in rows[0]  # lists are not final metrics
    md = (tmp_path / "summary.md").read_text().splitlines()
    assert md[2] == "| run | seed | status | eval/ok | loss |"
    assert md[4] == "| seed=0 | 0 | ok |  | 0.25 |"
    rec = json.loads((tmp_path / "sweep.json").read_text())
    assert rec["spec"] == "seed=0,1,2" and len(rec["runs"]) == 3
    with pytest.raises(KeyError):  # an error outside ``errors`` propagates
        sweep.run_sweep(
            runs, tmp_path / "x", lambda c, d: {}[0], log=lambda s: None, errors=(ValueError,)
        )


def test_a_restarted_sweep_keeps_its_finished_runs(tmp_path):
    """A sweep stopped in its third run and restarted with the same spec runs only the third
    and fourth; the same spec with another base config, or another spec, starts over."""
    spec = "seed=0,1,2,3"
    calls = []

    def run(config, run_dir, stop_at=None):
        calls.append(config.seed)
        if config.seed == stop_at:
            raise KeyboardInterrupt  # killed: outside ``errors``, it ends the sweep
        if config.seed == 1:
            raise ValueError("seed 1 failed")
        return {"loss": 0.5 + config.seed}

    runs = sweep.plan(_config(), spec)
    kw = dict(spec=spec, errors=(ValueError,), base_config={"lr": 1}, log=lambda s: None)
    with pytest.raises(KeyboardInterrupt):
        sweep.run_sweep(runs, tmp_path, lambda c, d: run(c, d, stop_at=2), **kw)
    assert calls == [0, 1, 2]
    calls.clear()
    results = sweep.run_sweep(runs, tmp_path, run, **kw)
    assert calls == [1, 2, 3]  # the failed run is tried again, the ok one kept
    assert [r.status for r in results] == ["ok", "failed: seed 1 failed", "ok", "ok"]
    assert [r.metrics.get("loss") for r in results] == [0.5, None, 2.5, 3.5]
    uninterrupted = tmp_path / "fresh"
    sweep.run_sweep(runs, uninterrupted, run, **kw)
    assert (tmp_path / "summary.csv").read_text() == (uninterrupted / "summary.csv").read_text()
    calls.clear()
    sweep.run_sweep(runs, tmp_path, run, **(kw | {"base_config": {"lr": 2}}))
    assert calls == [0, 1, 2, 3]


@pytest.fixture
def toy_job(monkeypatch):
    calls = []

    def job(config, workdir):
        (workdir / "out.txt").write_text("partial")
        if config.gail.lr > 1.0:
            raise ValueError(f"gail.lr={config.gail.lr} diverged")
        calls.append((config.seed, config.gail.lr))
        return {"final/loss": config.gail.lr * (config.seed + 1)}

    def validate_toy(c):
        check(c, "gail.lr", lo=0, lo_open=True)

    module = types.ModuleType("brachx_toy_job")
    module.validate, module.run = validate_toy, job
    monkeypatch.setitem(sys.modules, module.__name__, module)
    monkeypatch.setitem(cli.JOBS, "toy", module.__name__)
    return calls


def test_train_sweep_runs_each_combination_in_its_folder(tmp_path, toy_job, capsys):
    code = cli.train(_config(), tmp_path / "wd", "seed=0,1 gail.lr=0.5,0.25")
    assert code == 0
    assert toy_job == [(0, 0.5), (0, 0.25), (1, 0.5), (1, 0.25)]
    wd = tmp_path / "wd"
    for name in ("seed=0,gail.lr=0.5", "seed=1,gail.lr=0.25"):
        cfg = json.loads((wd / name / "config.json").read_text())
        assert f"seed={cfg['seed']},gail.lr={cfg['gail']['lr']}" == name
        assert "final/loss" in json.loads((wd / name / "metrics.json").read_text())
    rows = list(csv.DictReader((wd / "summary.csv").open()))
    assert [float(r["final/loss"]) for r in rows] == [0.5, 0.25, 1.0, 0.5]
    assert "summary" in capsys.readouterr().out


def test_train_rejects_a_bad_sweep_value_before_running(tmp_path, toy_job, capsys):
    code = cli.train(_config(), tmp_path / "wd", "seed=0,1 gail.lr=0.5,-1")
    err = capsys.readouterr().err.strip()
    assert code == 2 and toy_job == [] and not (tmp_path / "wd").exists()
    assert err == "train.py: sweep run seed=0,gail.lr=-1.0: config.gail.lr=-1.0: must be > 0"


def test_a_failing_run_leaves_nothing_behind(tmp_path, toy_job, capsys):
    wd = tmp_path / "wd"
    wd.mkdir()
    (wd / "keep.txt").write_text("mine")
    c = sweep.apply(_config(), {"gail.lr": 2.0})
    assert cli.train(c, wd, "") == 1
    assert sorted(p.name for p in wd.iterdir()) == ["keep.txt"]
    assert capsys.readouterr().err.strip() == "train.py: gail.lr=2.0 diverged"
    code = cli.train(_config(), tmp_path / "sw", "gail.lr=0.5,2")
    assert code == 1
    sw = tmp_path / "sw"
    assert (sw / "gail.lr=0.5" / "out.txt").exists() and not (sw / "gail.lr=2.0").exists()
    rows = list(csv.DictReader((sw / "summary.csv").open()))
    assert [r["status"] for r in rows] == ["ok", "failed: gail.lr=2.0 diverged"]


GRASP_TINY = [
    "--config.num_train_scenarios=2",
    "--config.num_val_scenarios=2",
    "--config.chunk=2",
    "--config.epochs=1",
    "--config.close_time=0.1",
    "--config.hold_time=0.1",
    "--config.settle_time=0.05",
    "--config.batch_size=16",
    "--config.record_every=10",
]


def _untimed(summary_csv: Path) -> list[dict[str, str]]:
    """The rows of a sweep's summary.csv without the wall-clock columns (``time/...``)."""
    with summary_csv.open() as f:
        return [
            {k: v for k, v in r.items() if not k.startswith("time/")} for r in csv.DictReader(f)
        ]


@pytest.mark.slow
def test_train_py_sweep_end_to_end_tiny_grasp(tmp_path, kill_when):
    tiny = GRASP_TINY
    cmd = [sys.executable, "train.py", "--config=configs/grasp.py", f"--workdir={tmp_path}"]
    out = subprocess.run(
        [*cmd, *tiny, "--sweep=seed=0,1 learning_rate=1e-3"],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert out.returncode == 0, out.stderr[-3000:]
    for name in ("seed=0,learning_rate=0.001", "seed=1,learning_rate=0.001"):
        assert json.loads((tmp_path / name / "config.json").read_text())["epochs"] == 1
        assert (tmp_path / name / "grasp_net" / "meta.json").exists()
    rows = list(csv.DictReader((tmp_path / "summary.csv").open()))
    assert [r["status"] for r in rows] == ["ok", "ok"] and float(rows[0]["val/mse"]) > 0
    assert (
        "| seed=1,learning_rate=0.001 | 1 | 0.001 | ok |" in (tmp_path / "summary.md").read_text()
    )

    # killed (SIGKILL) in its second run and restarted with the same command: the first run
    # is kept, the second run again, and the summary is the uninterrupted one
    again = tmp_path / "killed"
    cmd = [*cmd[1:-1], f"--workdir={again}", *tiny, "--sweep=seed=0,1 learning_rate=1e-3"]
    kill_when(cmd, (again / "sweep.json").exists)
    assert len(json.loads((again / "sweep.json").read_text())["runs"]) == 1
    out = subprocess.run([sys.executable, *cmd], capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    assert "1 of 2 runs done before, kept" in out.stdout, out.stdout
    assert _untimed(again / "summary.csv") == _untimed(tmp_path / "summary.csv")


@pytest.mark.slow
def test_sweep_on_ray_matches_the_local_runs(tmp_path):
    """A sweep of the grasp job (tiny) as Ray tasks on a Ray instance this test starts
    (joined by address, as a cluster is): each run's folder and summary row as the local
    backend writes them, with the same metrics (timings aside) and the same weights."""
    pytest.importorskip("ray")
    import os
    import secrets

    ray = Path(sys.executable).with_name("ray")
    port = 6391
    cmd = [sys.executable, "train.py", "--config=configs/grasp.py", *GRASP_TINY]
    spec = "--sweep=seed=0,1"
    # Ray starts a cluster with token authentication: the head and every client that joins
    # it share one token (here through the environment, as on a cluster's nodes)
    env = {**os.environ, "RAY_AUTH_TOKEN": secrets.token_hex(32)}
    started = subprocess.run(
        [str(ray), "start", "--head", f"--port={port}", "--num-cpus=2",
         "--include-dashboard=false"],
        capture_output=True, text=True, timeout=300, env=env,
    )  # fmt: skip
    assert started.returncode == 0, started.stderr[-2000:]
    try:
        out = subprocess.run(
            [*cmd, f"--workdir={tmp_path / 'ray'}", spec, "--sweep_backend=ray",
             f"--ray_address=127.0.0.1:{port}"],
            capture_output=True, text=True, timeout=900, env=env,
        )  # fmt: skip
    finally:
        subprocess.run([str(ray), "stop", "--force"], capture_output=True, timeout=120, env=env)
    assert out.returncode == 0, out.stdout[-2000:] + out.stderr[-3000:]
    assert "2 runs as Ray tasks on 2 CPUs" in out.stdout, out.stdout[-2000:]
    local = subprocess.run(
        [*cmd, f"--workdir={tmp_path / 'local'}", spec],
        capture_output=True, text=True, timeout=900,
    )  # fmt: skip
    assert local.returncode == 0, local.stderr[-3000:]
    rows = {where: _untimed(tmp_path / where / "summary.csv") for where in ("ray", "local")}
    assert [(r["run"], r["status"]) for r in rows["ray"]] == [("seed=0", "ok"), ("seed=1", "ok")]
    assert rows["ray"] == rows["local"]
    for name in ("seed=0", "seed=1"):
        a, b = (np.load(tmp_path / w / name / "held_out.npz") for w in ("ray", "local"))
        for key in b.files:
            np.testing.assert_array_equal(a[key], b[key], err_msg=f"{name} {key}")


@pytest.mark.parametrize(
    "flags, words",
    [
        (["--sweep_backend=ray"], "--sweep_backend=ray needs a --sweep"),
        (["--ray_address=auto", "--sweep=seed=0,1"], "--ray_address needs --sweep_backend=ray"),
        (["--sweep_backend=slurm", "--sweep=seed=0,1"], "--sweep_backend"),
    ],
)
def test_bad_backend_flags_are_one_line_and_exit_2(tmp_path, flags, words):
    out = subprocess.run(
        [sys.executable, "train.py", "--config=configs/experts.py",
         f"--workdir={tmp_path / 'w'}", *flags],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    err = out.stderr.strip()
    assert out.returncode == 2 and "\n" not in err and words in err, err
    assert not (tmp_path / "w").exists()
