"""The public API of :mod:`companion`: the law driven from a user's own code, and what the package depends on.

The package docstring's example runs here as a doctest, so the three lines it shows (build, step, read)
and the number it prints stay true in every run of the suite.
"""

from __future__ import annotations

import ast
import doctest
import subprocess
import sys
from pathlib import Path

import companion

ROOT = Path(__file__).resolve().parents[1]


def test_the_package_docstring_example_runs_and_prints_its_number():
    result = doctest.testmod(companion, optionflags=doctest.ELLIPSIS, report=True)
    assert result.failed == 0
    assert result.attempted == 6  # the import, two states, build, step, read


def test_every_public_name_is_there_and_the_law_is_the_core_one():
    from companion.guidance.law import EnclosingLaw, LawParams

    assert set(companion.__all__) >= {"EnclosingLaw", "LawParams", "Command", "PlanarState",
                                      "RelativeState", "relative_state", "Reference", "ReferenceSample"}
    for name in companion.__all__:
        assert getattr(companion, name) is not None, name
    assert companion.EnclosingLaw is EnclosingLaw and companion.LawParams is LawParams


def test_importing_the_package_loads_neither_plotting_nor_mavlink_nor_the_simulator():
    code = ("import sys, companion; print(sorted(m for m in ('matplotlib', 'pymavlink', 'scipy', 'sim', "
            "'enclose') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]"


def _imported_modules(path: Path) -> set[str]:
    """Every module ``path`` imports, at the top or inside a function."""
    names = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
        if isinstance(node, ast.Import):
            names |= {alias.name for alias in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module)
        elif isinstance(node, ast.Call) and getattr(node.func, "attr", getattr(node.func, "id", "")) in (
                "import_module", "__import__") and node.args and isinstance(node.args[0], ast.Constant):
            names.add(str(node.args[0].value))
    return names


def test_the_product_never_imports_the_simulator_or_the_command_line():
    files = sorted((ROOT / "companion").rglob("*.py"))
    assert len(files) > 20
    offending = {str(p.relative_to(ROOT)): sorted(m for m in _imported_modules(p)
                                                  if m.split(".")[0] in ("sim", "enclose"))
                 for p in files}
    assert {k: v for k, v in offending.items() if v} == {}
