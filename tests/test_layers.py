"""The package's layers (pyproject.toml's [tool.importlinter]) hold: no upward import, function-level
imports included, no cycle between the domain's subpackages; the library never imports `services`."""

import shutil
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def test_the_import_contracts_are_kept():
    exe = shutil.which("lint-imports", path=str(Path(sys.executable).parent))
    assert exe, "import-linter is part of the test extras"
    p = subprocess.run([exe, "--no-cache"], cwd=REPO, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-2000:]
    assert "4 kept, 0 broken" in p.stdout


def test_the_library_never_imports_the_services_package():
    offenders = [str(f.relative_to(REPO)) for f in (REPO / "evplanner").rglob("*.py")
                 if any(line.lstrip().startswith(("from services", "import services")) for line in f.read_text().splitlines())]
    assert offenders == []


MAX_DATAFLOW_FUNCTION_LINES = 40


def long_functions(folder: Path, limit: int) -> list[str]:
    """Functions (and methods, nested ones included) longer than `limit` lines in the `.py` files
    of `folder` and of its sub-packages, each as `path/in/folder.py:line name (n lines)`."""
    import ast

    out = []
    for f in sorted(folder.rglob("*.py")):
        for node in ast.walk(ast.parse(f.read_text(), str(f))):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)) and (n := node.end_lineno - node.lineno + 1) > limit:
                out.append(f"{f.relative_to(folder).as_posix()}:{node.lineno} {node.name} ({n} lines)")
    return out


def test_every_dataflow_function_is_at_most_40_lines(tmp_path):
    """The rule: a function's length runs from its `def` line to its last line (`end_lineno`),
    docstring, comments and blank lines inside it included, decorators excluded; every function
    and method in evplanner/dataflow/ (its sub-packages included) is at most 40 lines. The check
    itself is checked on a 41-line function (and a 40-line one that passes), at the top and in a
    sub-package."""
    body = "\n".join(f"    x{i} = {i}" for i in range(39))
    (tmp_path / "a.py").write_text(f"@staticmethod\ndef ok():\n{body}\n\n\ndef too_long():\n{body}\n    return 0\n")
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "b.py").write_text(f"class C:\n    def method(self):\n    {body.replace(chr(10), chr(10) + '    ')}\n        return 0\n")
    assert long_functions(tmp_path, MAX_DATAFLOW_FUNCTION_LINES) == ["a.py:44 too_long (41 lines)", "sub/b.py:2 method (41 lines)"]
    assert long_functions(REPO / "evplanner" / "dataflow", MAX_DATAFLOW_FUNCTION_LINES) == []
