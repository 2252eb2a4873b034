"""The learned grasp controller: network, tiny training run, checkpoints, held grasps.

Sizes are tiny so that the whole file runs in well under a minute of CPU; the
full-size numbers are in docs/grasp.md.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from brachx.control import grasp
from brachx.datasets import grasp_data
from brachx.learn import grasp_net
from brachx.utils.errors import CheckpointError

SHIPPED = grasp_net.SHIPPED
# Short scenarios for the tiny data set: enough for the hand to close and carry the robot.
TINY_EPISODE = grasp_data.EpisodeSettings(close_time=0.4, hold_time=0.2, record_every=2, chunk=16)
TINY_TRAIN = grasp_net.TrainSettings(hidden=(32, 32), learning_rate=3e-3, epochs=40, batch_size=64)


@functools.partial(jax.jit, static_argnums=(0, 2))
def _random_net(hidden=(64, 64), seed=0, limit=1.2) -> grasp_net.GraspNet:
    k1, k2, k3 = jax.random.split(jax.random.key(seed), 3)
    params = grasp_net.GraspMLP(hidden).init(k1, jnp.zeros((1, 32)))["params"]
    mean = jax.random.normal(k2, (32,))
    std = 0.5 + jax.random.uniform(k3, (32,))
    return grasp_net.GraspNet(params, mean, std, hidden, limit)


@functools.partial(jax.jit, static_argnums=0)
def _states(n: int, seed: int = 1) -> tuple[jax.Array, jax.Array]:
    k1, k2 = jax.random.split(jax.random.key(seed))
    return jax.random.uniform(k1, (n, 16), minval=-0.3, maxval=1.7), jax.random.normal(k2, (n, 16))


@pytest.fixture(scope="module")
def tiny_data():
    """Teacher data of 24 training and 4 held-out short scenarios (successful ones only)."""
    ranges = grasp_data.ScenarioRanges()
    k1, k2 = jax.random.split(jax.random.key(0))
    outs = [
        grasp_data.run_scenarios(
            grasp_data.sample_scenarios(k, n, ranges),
            grasp_data.teacher(1.2),
            None,
            TINY_EPISODE,
            record=True,
        )
        for k, n in ((k1, 24), (k2, 4))
    ]
    assert all(o.success.any() for o in outs), "the teacher failed every tiny scenario"
    return grasp_net.train_data(*(grasp_data.to_dataset(o) for o in outs)), outs


# --- network --------------------------------------------------------------------------


def test_network_shapes_and_clipping():
    net = _random_net()
    shapes = jax.tree.map(jnp.shape, net.params)
    assert [shapes[f"Dense_{i}"]["kernel"] for i in range(3)] == [(32, 64), (64, 64), (64, 16)]
    q, dq = _states(5)

    @jax.jit
    def outputs(net, q, dq):
        big = net.replace(params=jax.tree.map(lambda p: 100.0 * p, net.params))
        return (
            net(q[3], dq[3]),
            jax.vmap(net)(q, dq),
            jax.vmap(big.raw)(q, dq),
            jax.vmap(big)(q, dq),
        )

    one, batched, raw_big, tau_big = outputs(net, q, dq)
    assert one.shape == (16,) and batched.shape == (5, 16)
    np.testing.assert_allclose(batched[3], one, rtol=1e-6, atol=1e-7)
    assert float(jnp.abs(raw_big).max()) > 1.2  # the raw output exceeds the limit ...
    assert float(jnp.abs(tau_big).max()) <= 1.2 + 1e-6  # ... the executed one does not


def test_net_is_a_pytree_for_jit_without_recompiles():
    net = _random_net()
    f = jax.jit(lambda n, q, dq: jax.vmap(n)(q, dq))
    q, dq = _states(8)
    f(net, q, dq)
    other = _random_net(seed=3)
    np.testing.assert_allclose(f(other, q, dq), jax.vmap(other)(q, dq), rtol=1e-5, atol=1e-6)
    assert f._cache_size() == 1  # new weights are new leaves, not a new program


# --- scenarios and statistics -------------------------------------------------------------


def test_scenarios_are_seeded_and_in_range():
    r = grasp_data.ScenarioRanges()
    a = grasp_data.sample_scenarios(jax.random.key(7), 64, r)
    b = grasp_data.sample_scenarios(jax.random.key(7), 64, r)
    c = grasp_data.sample_scenarios(jax.random.key(8), 64, r)
    assert all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))
    assert not np.array_equal(a.bar_radius, c.bar_radius)
    assert a.finger_q0.shape == (64, 16) and a.arm_dq.shape == (64, 2)
    assert np.all((a.bar_radius >= 0.015) & (a.bar_radius <= 0.03))
    assert np.all((a.bar_offset[:, 0] >= 0) & (np.abs(a.bar_offset[:, 1]) <= 0.01))
    lim = grasp_data.finger_ranges()
    assert np.all((a.finger_q0 >= lim[:, 0] - 1e-6) & (a.finger_q0 <= lim[:, 1] + 1e-6))


def test_nominal_scenario_teacher_regressor_and_open_hand():
    """Success criterion on the nominal scenario: teacher and shipped regressor hold, an open
    hand (zero torques) drops the robot."""
    net = grasp_net.load_grasp_net(SHIPPED)
    sc = grasp_data.nominal_scenario(n=1)
    ep = grasp_data.EpisodeSettings()
    teacher = grasp_data.run_scenarios(sc, grasp_data.teacher(1.2), None, ep)
    learned = grasp_data.run_scenarios(sc, grasp_net.controller(net), None, ep)
    limp = grasp_data.run_scenarios(sc, lambda q, dq: np.zeros_like(q), None, ep)
    assert teacher.success[0] and learned.success[0], (teacher.slip, learned.slip)
    assert learned.slip[0] < 0.005 and learned.contact[0] and learned.finite[0]
    assert not limp.success[0] and limp.slip[0] > 0.05  # the robot falls


# --- training -----------------------------------------------------------------------------


def test_tiny_training_beats_constant_predictor_and_is_seeded(tiny_data):
    data, outs = tiny_data
    assert data.x.shape[1] == 32 and data.y.shape[1] == 16
    assert np.abs(np.asarray(data.y)).max() <= 1.2 + 1e-6  # the teacher respects the limit
    train = jax.jit(grasp_net.make_train(TINY_TRAIN, 1.2))
    net, hist = train(jax.random.key(0), data)
    var = float(jnp.var(data.y_val, axis=0).mean())  # MSE of the best constant per joint
    val = float(hist["val/mse"][-1])
    assert hist["val/mse"].shape == (TINY_TRAIN.epochs,)
    assert val < 0.2 * var, f"validation MSE {val:.3e} vs target variance {var:.3e}"
    assert float(hist["train/mse"][-1]) < 0.2 * float(hist["train/mse"][0])
    net2, _ = train(jax.random.key(0), data)
    net3, _ = train(jax.random.key(1), data)
    assert train._cache_size() == 1
    k = net.params["Dense_0"]["kernel"]
    assert np.array_equal(k, net2.params["Dense_0"]["kernel"])
    assert not np.array_equal(k, net3.params["Dense_0"]["kernel"])
    # Statistics come from the training inputs; a joint pinned at its limit gets the floor.
    np.testing.assert_allclose(net.mean, data.x.mean(axis=0), rtol=1e-5, atol=1e-6)
    assert float(net.std.min()) >= grasp_net.STD_FLOOR
    # Several seeds at once: vmap over the key, each seed as if trained alone.
    small = dataclasses.replace(TINY_TRAIN, epochs=2)
    one = jax.jit(grasp_net.make_train(small, 1.2))
    many = jax.jit(jax.vmap(grasp_net.make_train(small, 1.2), in_axes=(0, None)))
    keys = jax.random.split(jax.random.key(2), 2)
    nets, hists = many(keys, data)
    assert hists["val/mse"].shape == (2, 2)
    _, hist_b = one(keys[1], data)
    np.testing.assert_allclose(hists["val/mse"][1], hist_b["val/mse"], rtol=1e-4)


# --- checkpoints ------------------------------------------------------------------------


def test_checkpoint_round_trip_identical_outputs(tmp_path):
    net = _random_net(hidden=(64, 48), limit=0.9)
    path = grasp_net.save_grasp_net(tmp_path / "ck", net, {"note": "test"})
    loaded = grasp_net.load_grasp_net(path)
    assert loaded.hidden == (64, 48) and loaded.torque_limit == 0.9
    q, dq = _states(32)
    np.testing.assert_array_equal(jax.vmap(loaded)(q, dq), jax.vmap(net)(q, dq))
    np.testing.assert_array_equal(jax.jit(loaded)(q[0], dq[0]), jax.jit(net)(q[0], dq[0]))
    meta = json.loads((path / "meta.json").read_text())
    assert meta["info"] == {"note": "test"} and meta["joints"][:2] == ["ff_j0", "ff_j1"]
    # Saving again over it replaces it.
    other = _random_net(hidden=(64, 48), seed=5, limit=0.9)
    grasp_net.save_grasp_net(path, other)
    again = grasp_net.load_grasp_net(path)
    np.testing.assert_array_equal(jax.vmap(again)(q, dq), jax.vmap(other)(q, dq))


def _one_line_error(path, match: str) -> str:
    with pytest.raises(CheckpointError, match=match) as err:
        grasp_net.load_grasp_net(path)
    msg = str(err.value)
    assert "\n" not in msg and str(path.name) in msg
    return msg


def test_missing_and_incompatible_checkpoints_fail_clearly(tmp_path):
    _one_line_error(tmp_path / "nowhere", "no grasp-net checkpoint.*does not exist")
    path = grasp_net.save_grasp_net(tmp_path / "ck", _random_net())
    meta_file = path / "meta.json"
    meta = json.loads(meta_file.read_text())

    meta_file.write_text(json.dumps(meta | {"hidden": [32, 32]}))
    _one_line_error(path, "incompatible grasp-net checkpoint.*does not match hidden=\\[32, 32\\]")
    meta_file.write_text(json.dumps(meta | {"version": 99}))
    _one_line_error(path, "incompatible grasp-net checkpoint.*version 99")
    meta_file.write_text(json.dumps(meta | {"format": "something"}))
    _one_line_error(path, "not a grasp-net checkpoint")
    meta_file.write_text("{not json")
    _one_line_error(path, "unreadable")
    meta_file.unlink()  # as after a save interrupted before its last step
    _one_line_error(path, "meta.json missing")


def test_shipped_checkpoint_squeezes_like_the_teacher():
    """Its layout, and its torques on the teacher's closed grasp (the grip it holds with is
    measured in tests/test_shipped.py)."""
    meta = grasp_net.read_meta(SHIPPED)
    assert meta["hidden"] == [64, 64] and meta["torque_limit"] == 1.2
    net = grasp_net.load_grasp_net(SHIPPED)
    # On the teacher's closed grasp the regressor squeezes like the teacher.
    qpos = grasp.closed_start_qpos()
    qa = np.arange(3, 19)
    tau_net = np.asarray(net(jnp.asarray(qpos[qa], jnp.float32), jnp.zeros(16)))
    tau_teacher = grasp.close_torques(qpos[qa], np.zeros(16), 1.2)
    assert np.abs(tau_net - tau_teacher).max() < 0.15


# --- command line ---------------------------------------------------------------------------


@pytest.mark.slow
def test_cli_tiny_run_writes_config_metrics_and_checkpoint(tmp_path):
    tiny = [
        "--config.num_train_scenarios=2", "--config.num_val_scenarios=1", "--config.epochs=2",
        "--config.close_time=0.3", "--config.hold_time=0.2", "--config.hidden=(16,16)",
        "--config.batch_size=64",
    ]  # fmt: skip
    cmd = [sys.executable, "train.py", "--config=configs/grasp.py", f"--workdir={tmp_path}", *tiny]
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    assert "held-out grasp success, regressor:" in out.stdout and "Wilson" in out.stdout
    config = json.loads((tmp_path / "config.json").read_text())
    assert config["job"] == "grasp" and config["hidden"] == [16, 16] and config["epochs"] == 2
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert {"val/mse", "eval/teacher_success", "eval/net_success_lo"} <= set(metrics)
    assert grasp_net.load_grasp_net(tmp_path / "grasp_net").hidden == (16, 16)
    held_out = np.load(tmp_path / "held_out.npz")
    assert held_out["net_success"].shape == (1,) and held_out["scenario_finger_q0"].shape == (1, 16)
    bad = subprocess.run([*cmd, "--config.num_val_scenarios=0"], capture_output=True, text=True)
    # bad input is refused before anything runs (exit 2, the command line's contract)
    assert bad.returncode == 2 and "num_val_scenarios" in bad.stderr.strip().splitlines()[-1]


def test_dataset_keeps_only_successful_scenarios(tiny_data):
    _, outs = tiny_data
    out = outs[0]
    forced = out._replace(success=np.arange(len(out.success)) == 0)
    d = grasp_data.to_dataset(forced)
    assert d.q.shape == (out.q.shape[1], 16)
    np.testing.assert_array_equal(d.tau, out.tau[0].astype(np.float32))
    with pytest.raises(ValueError, match="record=True"):
        grasp_data.to_dataset(out._replace(q=None))
