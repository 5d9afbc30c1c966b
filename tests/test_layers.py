"""The architecture holds: layers, imports at module top, one stage table (DESIGN.md sections 1 and 4).

- test01: the import-linter contract of ``pyproject.toml`` is kept (``lint-imports``): ``matedit.core`` <-
  ``reference`` <- ``approx`` <- ``edit`` <- ``matedit.app``, nothing imports the applications.
- test02: no package module imports inside a function or class (an import there hides a cycle from the
  contract; imports sit at module top, so a cycle is an import error).
- test03: the stage table (``matedit.core.stages``) lists the stages of DESIGN.md section 4, in its order.
- test04: every package module imports on its own (no module depends on another being imported first).
"""
from __future__ import annotations

import ast
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from matedit.core import stages

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("matedit", "reference", "approx", "edit")
DESIGN = ROOT.parent / "shared" / "DESIGN.md"


def _modules():
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            yield path


def test01_layer_contract_is_kept():
    exe = shutil.which("lint-imports", path=str(Path(sys.executable).parent))
    assert exe, "lint-imports is not installed (pip install -e '.[test]')"
    proc = subprocess.run([exe], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "0 broken" in proc.stdout


def test02_imports_at_module_top():
    inner = []
    for path in _modules():
        tree = ast.parse(path.read_text(), filename=str(path))
        for node in ast.walk(tree):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
                for sub in ast.walk(node):
                    if isinstance(sub, (ast.Import, ast.ImportFrom)):
                        inner.append(f"{path.relative_to(ROOT)}:{sub.lineno}")
    assert not inner, f"imports inside functions or classes: {inner}"


@pytest.mark.skipif(not DESIGN.exists(), reason="../shared/DESIGN.md is not beside this checkout")
def test03_stage_table_follows_the_design():
    text = DESIGN.read_text()
    section = text[text.index("## 4. Stages"):text.index("## 5.")]
    design = re.findall(r"^\| `([a-z0-9]+)` \|", section, flags=re.M)
    assert design and list(stages.names()) == design
    assert stages.stage("full").needs_caches and not stages.stage("direct").needs_caches
    assert "translucent" not in stages.stages_for_scene(has_medium=False)
    assert "translucent" in stages.stages_for_scene(has_medium=True)


_IMPORT_ALONE = """
import importlib, sys
failed = []
for name in sys.argv[1:]:
    for m in [m for m in sys.modules if m.split(".")[0] in {packages!r}]:
        del sys.modules[m]
    try:
        importlib.import_module(name)
    except Exception as exc:
        failed.append(f"{{name}}: {{type(exc).__name__}}: {{exc}}")
print("\\n".join(failed))
sys.exit(1 if failed else 0)
"""


def test04_every_module_imports_alone():
    """Each module imported first, in a fresh set of matedit modules (Mitsuba and Dr.Jit stay loaded)."""
    names = []
    for path in _modules():
        rel = path.relative_to(ROOT).with_suffix("")
        if rel.as_posix() != "matedit/__main__":
            names.append(".".join(rel.parts[:-1] if rel.name == "__init__" else rel.parts))
    code = _IMPORT_ALONE.format(packages=set(PACKAGES))
    proc = subprocess.run([sys.executable, "-c", code, *names], cwd=ROOT, capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
