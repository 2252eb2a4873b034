"""Where brachx finds its shipped files: the repository root, data and checkpoints."""

from __future__ import annotations

from pathlib import Path

PACKAGE_DIR = Path(__file__).resolve().parent.parent  # brachx/
REPO_ROOT = PACKAGE_DIR.parent
DATA_DIR = PACKAGE_DIR / "data"  # shipped datasets and the nominal reference (package data)
CHECKPOINTS_DIR = REPO_ROOT / "checkpoints"  # shipped networks
CONFIGS_DIR = REPO_ROOT / "configs"  # job config files
MJCF_DIR = REPO_ROOT / "mjcf"  # the generated default MJCF
