"""The PD tracking law and its reference interpolant, and the dataset job."""

from __future__ import annotations

import json
import re

import jax.numpy as jnp
import numpy as np
import pytest

from brachx.app import cli
from brachx.control import pd
from brachx.datasets import experts
from brachx.robot.config import default_robot
from brachx.utils.configs import load_config
from brachx.utils.paths import CONFIGS_DIR, REPO_ROOT

pytestmark = pytest.mark.usefixtures("float64_module")


def test_reference_interpolation_and_pd_law():
    t = jnp.linspace(0.0, 1.0, 5)
    x = jnp.stack([t**2, t, 2 * t, jnp.ones_like(t)], 1)
    dx = jnp.stack([2 * t, jnp.ones_like(t), 2 * jnp.ones_like(t), jnp.zeros_like(t)], 1)
    ref = pd.Reference(t=t, x=x, dx=dx, u=t[:, None])
    for tk, xk in zip(t, x, strict=True):
        np.testing.assert_allclose(pd.reference_at(ref, tk)[0], xk, atol=1e-14)
    xm, um = pd.reference_at(ref, jnp.asarray(0.3))
    np.testing.assert_allclose(xm, [0.09, 0.3, 0.6, 1.0], atol=1e-14)  # quadratic is exact
    np.testing.assert_allclose(um, [0.3], atol=1e-14)
    np.testing.assert_allclose(pd.reference_at(ref, jnp.asarray(2.0))[0], x[-1])
    g = pd.PDGains(kp=jnp.asarray(10.0), kd=jnp.asarray(1.0))
    assert float(pd.pd_torque(g, 0.0, 0.0, 0.1, 0.5, 12.0)) == pytest.approx(1.5)
    assert float(pd.pd_torque(g, 0.0, 0.0, 5.0, 0.0, 12.0)) == 12.0
    assert float(pd.pd_torque(g, 0.0, 0.0, -5.0, 0.0, 12.0)) == -12.0


# the experts job on 3 small problems in two chunks, the second padded
TINY = dict(num_experts=3, num_nodes=11, solve_chunk=2)


def _experts_cli(workdir) -> list[str]:
    """``train.py`` running the job with the fields of :data:`TINY`."""
    flags = [f"--config.{k}={v}" for k, v in TINY.items()]
    return ["train.py", "--config=configs/experts.py", f"--workdir={workdir}", *flags]


def _tiny_config():
    """The config of :func:`_experts_cli`, for a run in this process."""
    c = load_config(CONFIGS_DIR / "experts.py")
    c.update(TINY)
    return c


@pytest.mark.slow
def test_experts_job_tiny_and_resumed_after_a_kill(tmp_path, kill_when, capsys):
    # run here, through train.py's entry: the resume below reuses its compiled solver
    assert cli.train(_tiny_config(), tmp_path) == 0
    out = capsys.readouterr().out
    printed = re.search(r"experts: (\d+) / 3 converged", out)
    assert printed, out[-2000:]
    cfg = json.loads((tmp_path / "config.json").read_text())
    assert cfg["job"] == "experts" and cfg["num_experts"] == 3
    nominal = np.load(tmp_path / "nominal.npz")
    for key in ("t", "x", "u", "x0", "xF", "T", "N", "objective", "max_defect", "param_mass"):
        assert key in nominal.files
    assert nominal["x"].shape == (11, 4) and float(nominal["max_defect"]) <= 1e-6
    data = experts.load_experts(tmp_path / "experts.npz", converged_only=False)
    assert set(experts.SCHEMA) - {"config_json"} <= set(data.arrays)
    k = data.arrays["converged"].shape[0]
    assert k == 3 and data.config["num_experts"] == 3
    steps = int(round(cfg["horizon"] / 0.002))
    assert data.states.shape == (3, steps + 1, 5) and data.torques.shape == (3, steps, 1)
    conv = data.arrays["converged"]
    assert int(printed.group(1)) == int(conv.sum()) == 3  # all three small problems solve
    kept = experts.load_experts(tmp_path / "experts.npz")
    assert kept.states.shape[0] == 3 and np.all(np.isfinite(kept.states))
    a = data.arrays
    # Each plan joins its robot's start to its target at rest, and PD follows it from the
    # plan's own start: the rollout begins at x0 and the hand ends near the next bar.
    np.testing.assert_allclose(a["x_opt"][:, 0], a["x0"], atol=1e-6)
    np.testing.assert_allclose(a["x_opt"][:, -1], a["xF"], atol=1e-6)
    np.testing.assert_allclose(kept.states[:, 0, 1:], a["x0"], atol=1e-5)
    assert np.all(a["max_defect"] <= 1e-6) and np.all(a["hand_error"] < 0.10)
    assert not np.allclose(a["x0"][0], a["x0"][1])  # perturbed starts, not copies
    assert sorted(p.name for p in (tmp_path / "chunks").iterdir()) == [
        "solve_0.npz", "solve_1.npz", "store.json"
    ]  # fmt: skip
    assert re.search(r"experts: solve: chunk 2/2 done", out), out[-2000:]

    # train.py killed (SIGKILL) once its first chunk is solved, then the same config resumed
    # here: the run solves only the rest and writes the same experts.npz, to the bit (the
    # killed process's chunk included).
    again = tmp_path / "killed"
    cmd = _experts_cli(again)
    printed = kill_when(cmd, (again / "chunks" / "solve_0.npz").exists, cwd=REPO_ROOT)
    assert not (again / "experts.npz").exists(), printed
    first = (again / "chunks" / "solve_0.npz").stat().st_mtime_ns
    assert cli.train(_tiny_config(), again) == 0
    assert (again / "chunks" / "solve_0.npz").stat().st_mtime_ns == first  # read, not re-solved
    resumed = experts.load_experts(again / "experts.npz", converged_only=False)
    assert resumed.config == data.config
    for key, v in data.arrays.items():
        np.testing.assert_array_equal(resumed.arrays[key], v, err_msg=key)


def test_course_experts_swing_from_their_starts_to_their_own_bars(tmp_path, capsys):
    """``targets=course``: each expert swings a drawn swing of a course, from a course's start
    or from where a drawn catch left it, and its plan ends with the hand on its own bar."""
    c = _tiny_config()
    c.update(targets="course", gap_min=0.36, gap_max=0.5, first_fraction=0.5, seed=3)
    assert cli.train(c, tmp_path) == 0
    a = experts.load_experts(tmp_path / "experts.npz", converged_only=False).arrays
    bar = a["bar_offset"]
    assert bar.shape == (3, 2) and len({tuple(b) for b in bar}) == 3
    assert np.all((bar[:, 0] >= 0.36) & (bar[:, 0] <= 0.5))
    assert np.all((bar[:, 1] >= -0.08) & (bar[:, 1] <= 0.08))
    assert np.all(a["converged"]), capsys.readouterr().out[-2000:]
    (l1, l2), (q1, q2) = a["link_length"].T, a["xF"][:, :2].T
    x = l1 * np.sin(q1) + l2 * np.sin(q1 + q2)
    hand = np.stack([x, -l1 * np.cos(q1) - l2 * np.cos(q1 + q2)], 1)
    np.testing.assert_allclose(hand, bar, atol=1e-9)  # the target posture reaches the bar
    np.testing.assert_allclose(a["x_opt"][:, -1], a["xF"], atol=1e-6)
    assert np.all(a["hand_error"] < 0.10)  # PD's rollout ends near its own bar
    # a file from before course targets holds row swings: the next bar of the row
    row = experts.load_experts(experts.SHIPPED_EXPERTS).arrays["bar_offset"]
    np.testing.assert_allclose(row, np.tile([default_robot().spacing, 0.0], (len(row), 1)))


@pytest.mark.parametrize(
    "over, words",
    [
        (dict(gap_min=0.5, gap_max=0.4), "config.gap_min=0.5 must not exceed config.gap_max=0.4"),
        (dict(gap_max=0.7), "config.gap_max=0.7, config.step_min=-0.08, config.step_max=0.08"),
    ],
)
def test_course_targets_with_bad_ranges_are_refused(tmp_path, capsys, over, words):
    c = _tiny_config()
    c.update(targets="course", **over)
    assert cli.train(c, tmp_path / "run") == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and words in err, err
    assert not (tmp_path / "run").exists()
