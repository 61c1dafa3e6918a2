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
    assert "3 kept, 0 broken" in p.stdout


def test_the_library_never_imports_the_services_package():
    offenders = [str(f.relative_to(REPO)) for f in (REPO / "evplanner").rglob("*.py")
                 if any(line.lstrip().startswith(("from services", "import services")) for line in f.read_text().splitlines())]
    assert offenders == []
