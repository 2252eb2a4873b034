"""Bad config values of every job are refused before anything runs; good ones are accepted.

A property test over every field of every config (``configs/<job>.py``): values drawn outside
a field's domain (NaN, +-inf, below the lower or above the upper bound, huge, wrong types)
make :func:`brachx.app.cli.train` return 2 with one line on stderr naming the field and the
value, and leave no workdir; values drawn inside the domain reach the job's ``run`` (which
the test replaces so that nothing long starts).  Each job's domains are its ``FIELDS`` table
(:mod:`brachx.utils.checks`); its ``FREE`` fields (the job's name, paths) must be strings.
"""

from __future__ import annotations

import copy
import functools
import itertools
import json
import math
import shutil
import subprocess
import sys
from pathlib import Path

import ml_collections
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from brachx.app import cli
from brachx.jobs import JOBS, job_module
from brachx.utils.checks import (
    Choice,
    ConflictError,
    Flag,
    Int,
    Names,
    Numbers,
    Real,
    Widths,
    show,
)
from brachx.utils.configs import load_config

REPO = Path(__file__).resolve().parents[2]
GAIL_DIRS = ("checkpoints/gail_plain", "checkpoints/gail_pre_finetune")
# deterministic and small: about 40 s for every field of every job on one core
_SETTINGS = dict(
    deadline=None,
    derandomize=True,
    database=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture],
)
BAD_EXAMPLES = settings(max_examples=8, **_SETTINGS)
GOOD_EXAMPLES = settings(max_examples=4, **_SETTINGS)


class Reached(Exception):
    """The job's run was called: validation accepted the config."""


@pytest.fixture(autouse=True)
def no_runs(monkeypatch):
    """Every job's ``run`` raises :class:`Reached`, so a missed check fails at once."""

    def run(config, workdir, *args, **kwargs):
        raise Reached

    for job in JOBS:
        monkeypatch.setattr(job_module(job), "run", run)


@functools.cache
def _defaults(job: str) -> dict:
    return load_config(REPO / "configs" / f"{job}.py").to_dict()


def _config(job: str, key: str, value) -> ml_collections.ConfigDict:
    """The job's default config with ``key`` set to ``value`` as given (a ConfigDict built from
    a dict does not coerce, so validate sees a wrong type as a wrong type)."""
    d = copy.deepcopy(_defaults(job))
    d[key] = value
    return ml_collections.ConfigDict(d)


FIELDS = [(job, key) for job in JOBS for key in _defaults(job)]


def _domain(job: str, key: str):
    return job_module(job).FIELDS.get(key)


# --- the values ------------------------------------------------------------------------------

NOT_NUMBERS = ["1.0", "", None, True, False, [1.0], (1,)]


def _below(lo, lo_open, integer=False):
    if integer:
        return st.integers(max_value=lo - 1) | st.just(-(10**30))
    return st.floats(max_value=lo, exclude_max=not lo_open, min_value=-1e308) | st.just(-1e300)


def _above(hi, hi_open, integer=False):
    if integer:
        return st.integers(min_value=hi + 1) | st.just(10**30)
    return st.floats(min_value=hi, exclude_min=not hi_open, max_value=1e308) | st.just(1e300)


def bad_values(dom) -> st.SearchStrategy:
    """Values outside domain ``dom`` (None: a free field, which must be a string)."""
    if dom is None:
        return st.sampled_from([3, 1.5, True, None, ["a"]])
    if isinstance(dom, Real):
        wrong = st.sampled_from([math.nan, math.inf, -math.inf, *NOT_NUMBERS])
        return wrong | _below(dom.lo, dom.lo_open) | _above(dom.hi, dom.hi_open)
    if isinstance(dom, Int):
        floats = st.floats(allow_nan=True) | st.just(float(dom.lo))  # a float is no integer
        wrong = st.sampled_from([math.nan, math.inf, *NOT_NUMBERS]) | floats
        return wrong | _below(dom.lo, False, True) | _above(dom.hi, False, True)
    if isinstance(dom, Flag):
        return st.sampled_from([1, 0, 1.0, "True", "", None])
    if isinstance(dom, Choice):
        return st.sampled_from(["nosuch", "", dom.choices[0].upper(), 1, None, True, 2.5])
    if isinstance(dom, Widths):
        return st.sampled_from(
            [(), (0,), (-3,), (1.5,), (True,), (dom.hi + 1,), (4,) * (dom.max_len + 1)]
            + ["64,64", 64, None, (10**30,)]
        )
    if isinstance(dom, Numbers):
        big = f"{dom.hi * 2 + 1:g}"
        return st.sampled_from(
            ["", ",", "a", "nan", "inf", "-1", big, f"0,{big}", "1e300", "1,x", 1.0, 5, None]
        )
    if isinstance(dom, Names):
        bad = ["", ",", "nosuch", f"{dom.choices[0]},nosuch", 3, None, "gail@/etc"]
        bad += ["gail@/no/such/dir", "gail@checkpoints/grasp_net", "gail@"]
        bad += [c for c in ("pd", "pd_nominal", "gail") if c not in dom.choices]
        return st.sampled_from(bad)
    raise AssertionError(f"no bad values for domain {dom!r}")


def good_values(dom) -> st.SearchStrategy:
    """Values inside domain ``dom``."""
    if isinstance(dom, Real):
        inside = st.floats(
            dom.lo, dom.hi, exclude_min=dom.lo_open, exclude_max=dom.hi_open, allow_nan=False
        )
        lo = math.floor(dom.lo) + 1 if dom.lo_open else math.ceil(dom.lo)
        hi = math.ceil(dom.hi) - 1 if dom.hi_open else math.floor(dom.hi)
        if lo <= hi:  # an int where a number is asked for is fine too
            inside |= st.integers(lo, hi)
        return inside
    if isinstance(dom, Int):
        return st.integers(dom.lo, dom.hi)
    if isinstance(dom, Flag):
        return st.booleans()
    if isinstance(dom, Choice):
        return st.sampled_from(dom.choices)
    if isinstance(dom, Widths):
        return st.lists(st.integers(1, dom.hi), min_size=1, max_size=dom.max_len).map(tuple)
    if isinstance(dom, Numbers):
        num = st.floats(dom.lo, dom.hi, allow_nan=False)
        return st.lists(num, min_size=1, max_size=4).map(lambda v: ",".join(map(repr, v)))
    if isinstance(dom, Names):
        names = list(dom.choices) + [f"{p}{d}" for p in dom.prefixes for d in GAIL_DIRS]
        return st.lists(st.sampled_from(names), min_size=1, max_size=3).map(",".join)
    raise AssertionError(f"no good values for domain {dom!r}")


# --- the properties --------------------------------------------------------------------------


@pytest.mark.parametrize("job", JOBS)
def test_every_field_has_a_domain_or_is_declared_free(job):
    module = job_module(job)
    keys = set(_defaults(job))
    assert set(module.FIELDS) | set(module.FREE) == keys
    assert not set(module.FIELDS) & set(module.FREE)
    for key, dom in module.FIELDS.items():
        if isinstance(dom, (Real, Int)):  # every number has both bounds
            assert dom.lo is not None and dom.hi is not None, (job, key, dom)


_counter = itertools.count()


@pytest.mark.parametrize("job, key", FIELDS)
@BAD_EXAMPLES
@given(data=st.data())
def test_bad_values_are_refused_in_one_line_before_anything_is_written(
    job, key, data, tmp_path, capsys
):
    value = data.draw(bad_values(_domain(job, key)), label=f"{job}.{key}")
    c = _config(job, key, value)
    workdir = tmp_path / f"w{next(_counter)}"
    capsys.readouterr()
    code = cli.train(c, workdir)
    err = capsys.readouterr().err.strip()
    assert code == 2, (key, value, err)
    assert err and "\n" not in err and err.startswith("train.py: "), err
    assert (f"config.{key}=" if key != "job" else "job ") in err, err
    assert show(c[key]) in err, err
    assert not workdir.exists()


@pytest.mark.parametrize("job, key", [f for f in FIELDS if _domain(*f) is not None])
@GOOD_EXAMPLES
@given(data=st.data())
def test_values_inside_the_domain_are_accepted(job, key, data, tmp_path, capsys):
    value = data.draw(good_values(_domain(job, key)), label=f"{job}.{key}")
    c = _config(job, key, value)
    try:
        cli.train(c, tmp_path / f"w{next(_counter)}")
    except Reached:
        return
    err = capsys.readouterr().err.strip()
    # only a combination with another field's default may refuse it, naming the field
    with pytest.raises(ConflictError) as conflict:
        cli.validate(c)
    assert f"config.{key}=" in str(conflict.value), (value, err)


# --- input checkpoints -----------------------------------------------------------------------


def _corrupt(tmp_path: Path, text: str, like: str = "checkpoints/grasp_net") -> Path:
    d = tmp_path / "ckpt"
    shutil.copytree(REPO / like, d)
    (d / "meta.json").write_text(text)
    return d


@pytest.mark.parametrize(
    "job, key, make, words",
    [
        ("eval", "gail_checkpoint", lambda t: "/etc", "no meta.json and no training steps"),
        ("table1", "controllers", lambda t: "gail@/etc", "no meta.json"),
        (
            "table1",
            "controllers",
            lambda t: f"pd,gail@{REPO / 'checkpoints/grasp_net'}",
            "is not a GAIL policy checkpoint",
        ),
        ("eval", "grasp_checkpoint", lambda t: str(_corrupt(t, "{not json")), "unreadable"),
        ("eval", "grasp_checkpoint", lambda t: str(_corrupt(t, '{"format": "brach')), "unreadable"),
        (
            "eval",
            "grasp_checkpoint",
            lambda t: str(REPO / "checkpoints" / "gail"),
            "is not a grasp-net checkpoint",
        ),
        ("gail_finetune", "gail_checkpoint", lambda t: str(t), "no meta.json"),
        (
            "gail_finetune",
            "gail_checkpoint",
            lambda t: str(_corrupt(t, "[]", "checkpoints/gail")),
            "is not a GAIL policy checkpoint",
        ),
    ],
)
def test_bad_input_checkpoints_are_refused_before_compiling(
    tmp_path, capsys, job, key, make, words
):
    value = make(tmp_path)
    c = _config(job, key, value)
    if key == "gail_checkpoint" and job == "eval":
        c.controllers = "gail"
    workdir = tmp_path / "run"
    code = cli.train(c, workdir)
    err = capsys.readouterr().err.strip()
    assert code == 2 and "\n" not in err and f"config.{key}=" in err and words in err, err
    assert not workdir.exists()


def test_an_incomplete_policy_checkpoint_is_refused(tmp_path, capsys):
    d = tmp_path / "pol"
    d.mkdir()
    shutil.copy(REPO / "checkpoints" / "gail" / "meta.json", d / "meta.json")  # no state/
    c = _config("eval", "controllers", f"gail@{d}")
    assert cli.train(c, tmp_path / "run") == 2
    err = capsys.readouterr().err.strip()
    assert "incomplete GAIL policy checkpoint" in err and "\n" not in err
    meta = json.loads((d / "meta.json").read_text())
    assert meta["format"] == "brachx.gail_policy"  # the copy itself is a policy's header


# --- the command lines -----------------------------------------------------------------------


@pytest.mark.parametrize(
    "script, job, override, words",
    [
        ("train.py", "grasp", "hold_time=1e300", "config.hold_time=1e+300: must be > 0 and <= 10"),
        ("train.py", "gail", "num_envs=10000000", "config.num_envs=10000000: must be >= 1"),
        ("train.py", "gail_finetune", "seed=0", "config.seed=0: must be >= 1"),
        ("eval.py", "table1", "controllers=pd,gail@/etc", "config.controllers='pd,gail@/etc'"),
        ("eval.py", "eval", "episodes=1000000000000", "config.episodes=1000000000000"),
    ],
)
def test_each_command_line_refuses_a_bad_value(tmp_path, script, job, override, words):
    workdir = tmp_path / "run"
    out = subprocess.run(
        [
            sys.executable,
            script,
            f"--config=configs/{job}.py",
            f"--workdir={workdir}",
            f"--config.{override}",
        ],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=REPO,
    )
    err = out.stderr.strip()
    assert out.returncode == 2 and "\n" not in err and "Traceback" not in err, out.stderr[-2000:]
    assert err.startswith(f"{script}: ") and words in err, err
    assert not workdir.exists()
