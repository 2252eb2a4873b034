"""The package's architecture: layer contracts (import-linter), module size, module docstrings,
and docs that describe the system rather than its history."""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
PACKAGE = REPO / "brachx"
MAX_LINES = 600
HISTORY = re.compile(r"session [0-9]|issue [0-9]", re.IGNORECASE)


def _modules() -> list[Path]:
    return sorted(PACKAGE.rglob("*.py"))


def test_layer_contracts_hold():
    """Each layer imports only from the layers below it, and no package has an import circle
    (the contracts in pyproject.toml)."""
    from importlinter.cli import lint_imports

    assert lint_imports(config_filename=str(REPO / "pyproject.toml")) == 0


def test_a_broken_layer_is_caught(tmp_path, monkeypatch):
    """The contracts see an upward import: a copy of the package where the robot layer
    imports the learning layer fails them."""
    import shutil
    import sys

    from importlinter.cli import lint_imports

    copy = tmp_path / "brachx"
    shutil.copytree(PACKAGE, copy, ignore=shutil.ignore_patterns("__pycache__", "data"))
    cfg = copy / "robot" / "config.py"
    cfg.write_text(cfg.read_text() + "\nfrom brachx.learn import grasp_net  # noqa: E402\n")
    shutil.copy(REPO / "pyproject.toml", tmp_path / "pyproject.toml")
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(sys, "path", [str(tmp_path), *sys.path])
    for name in [m for m in sys.modules if m == "brachx" or m.startswith("brachx.")]:
        monkeypatch.delitem(sys.modules, name)
    assert lint_imports(config_filename=str(tmp_path / "pyproject.toml"), no_cache=True) != 0


@pytest.mark.parametrize("path", _modules(), ids=lambda p: str(p.relative_to(REPO)))
def test_module_is_short_and_says_what_it_owns(path):
    text = path.read_text()
    assert len(text.splitlines()) <= MAX_LINES, f"{path.name}: {len(text.splitlines())} lines"
    doc = ast.get_docstring(ast.parse(text))
    assert doc and len(doc.split()) >= 5, f"{path}: no module docstring saying what it owns"


def test_docs_describe_the_system_not_its_history():
    files = [REPO / "README.md", *sorted((REPO / "docs").glob("*.md"))]
    for folder in ("brachx", "configs", "tests"):
        files += sorted((REPO / folder).rglob("*.py"))
    hits = [
        f"{f.relative_to(REPO)}:{i}: {line.strip()[:80]}"
        for f in files
        for i, line in enumerate(f.read_text().splitlines(), 1)
        if HISTORY.search(line) and f != Path(__file__)
    ]
    assert not hits, "\n".join(hits)
