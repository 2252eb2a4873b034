"""Shared fixtures: models are built once per session (they are pure functions of the config)."""

from __future__ import annotations

import jax
import pytest

from brachx.control import grasp
from brachx.robot import mjcf, swing_model
from brachx.robot.config import default_robot


@pytest.fixture(scope="session")
def cfg():
    return default_robot()


@pytest.fixture(scope="session")
def full_model(cfg):
    return mjcf.build_full_model(cfg)


@pytest.fixture(scope="session")
def swing(cfg):
    return swing_model.build_swing_model(cfg, hand_b="rigid")  # the paper's 2-DOF model


@pytest.fixture(scope="session")
def closed_qpos(cfg):
    return grasp.closed_start_qpos(cfg)


@pytest.fixture(scope="module")
def float64_module():
    """Float64 for one test module (a module-level switch would leak into every later test)."""
    previous = jax.config.jax_enable_x64
    jax.config.update("jax_enable_x64", True)
    yield
    jax.config.update("jax_enable_x64", previous)
