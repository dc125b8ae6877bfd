"""drivers/ stands alone (like python-can): no module, and no doctest, imports cellctl.
import-linter checks the modules; the doctests are text it does not see."""

from __future__ import annotations

import ast
import doctest
from pathlib import Path

DRIVERS = Path(__file__).resolve().parents[2] / "drivers"


def _imported(source: str) -> list[str]:
    found = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            found += [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            found.append(node.module)
    return found


def _doctest_source(path: Path) -> str:
    parser = doctest.DocTestParser()
    tree = ast.parse(path.read_text(encoding="utf-8"))
    texts = [ast.get_docstring(node, clean=False) or "" for node in ast.walk(tree)
             if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef))]
    return "\n".join(example.source for text in texts for example in parser.get_examples(text))


def test_no_driver_module_or_doctest_imports_cellctl():
    offenders = []
    for path in sorted(DRIVERS.rglob("*.py")):
        for where, source in (("module", path.read_text(encoding="utf-8")), ("doctest", _doctest_source(path))):
            offenders += [f"{path.relative_to(DRIVERS.parent)} ({where}) imports {name}"
                          for name in _imported(source) if name == "cellctl" or name.startswith("cellctl.")]
    assert offenders == []


def test_the_check_sees_an_import_in_a_doctest(tmp_path):
    bad = tmp_path / "bad.py"
    bad.write_text('"""\n>>> from cellctl.config.loader import model_from_data\n"""\n')
    assert _imported(_doctest_source(bad)) == ["cellctl.config.loader"]
