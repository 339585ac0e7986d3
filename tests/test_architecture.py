"""The package's architecture rules (docs/architecture.md "Import rules" and "Size rules").

The import contracts themselves are import-linter's (``lint-imports`` in ``.ci/run``,
``[tool.importlinter]`` in pyproject.toml); these tests check the size rules, the contact
model's constants and that the contracts can fail at all (imports at run time that would load
torch: tests/test_tables.py).
"""

from __future__ import annotations

import ast
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PACKAGE = REPO / "physmotion"
LINT_IMPORTS = Path(sys.executable).with_name("lint-imports")

MODULE_LINES = 600
MODULE_LINES_MAX = 800
FUNCTION_LINES = 80
LONG_MODULE = "# long module:"
LONG_FUNCTION = "# long function:"


def _modules() -> list[Path]:
    return sorted(PACKAGE.rglob("*.py"))


def test_no_module_is_too_long_without_a_reason():
    too_long = []
    for path in _modules():
        lines = path.read_text().splitlines()
        if len(lines) > MODULE_LINES_MAX:
            too_long.append(f"{path.relative_to(REPO)}: {len(lines)} lines (> {MODULE_LINES_MAX})")
        elif len(lines) > MODULE_LINES and not lines[0].startswith(LONG_MODULE):
            too_long.append(
                f"{path.relative_to(REPO)}: {len(lines)} lines, first line not {LONG_MODULE!r}"
            )
    assert not too_long, "\n".join(too_long)


def test_no_function_is_too_long_without_a_reason():
    too_long = []
    for path in _modules():
        source = path.read_text()
        lines = source.splitlines()
        for node in ast.walk(ast.parse(source)):
            if not isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                continue
            length = node.end_lineno - node.lineno + 1
            # The reason sits between the signature and the first statement (the docstring).
            header = lines[node.lineno - 1 : node.body[0].lineno - 1]
            if length > FUNCTION_LINES and not any(
                line.strip().startswith(LONG_FUNCTION) for line in header
            ):
                too_long.append(f"{path.relative_to(REPO)}:{node.lineno} {node.name}: {length}")
    assert not too_long, "functions over 80 lines without a reason:\n" + "\n".join(too_long)


def _lint_imports(root: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(root)}
    return subprocess.run(
        [str(LINT_IMPORTS), "--config", str(REPO / "pyproject.toml"), "--no-cache"],
        capture_output=True,
        text=True,
        cwd=root,
        env=env,
        check=False,
    )


@pytest.mark.skipif(not LINT_IMPORTS.exists(), reason="import-linter is not installed")
def test_a_planted_upward_import_breaks_the_contracts(tmp_path):
    shutil.copytree(PACKAGE, tmp_path / "physmotion", ignore=shutil.ignore_patterns("__pycache__"))
    assert _lint_imports(tmp_path).returncode == 0, "the contracts must hold on the package"
    skeleton = tmp_path / "physmotion" / "body" / "skeleton.py"
    skeleton.write_text(skeleton.read_text() + "\nfrom physmotion.fitting import kinfit  # noqa\n")
    proc = _lint_imports(tmp_path)
    assert proc.returncode != 0
    assert "physmotion.body.skeleton -> physmotion.fitting.kinfit" in proc.stdout


def test_the_contact_model_constants_are_defined_once():
    names = {"NUM_CONTACTS", "FRICTION_MU", "N_CONTACTS", "MU"}
    definitions = []
    for path in _modules():
        for node in ast.walk(ast.parse(path.read_text())):
            targets = node.targets if isinstance(node, ast.Assign) else []
            if isinstance(node, ast.AnnAssign):
                targets = [node.target]
            definitions += [
                (str(path.relative_to(REPO)), t.id)
                for t in targets
                if isinstance(t, ast.Name) and t.id in names
            ]
    assert sorted(definitions) == [
        ("physmotion/body/contacts.py", "FRICTION_MU"),
        ("physmotion/body/contacts.py", "NUM_CONTACTS"),
    ]
