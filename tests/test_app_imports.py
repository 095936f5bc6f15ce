"""The import rule of the firmware apps (issue 14): an app imports only ``firmware_py.app``,
``firmware_py.params`` and ``firmware_py.control`` (and the standard library), never another
app, hostsim or tools; ``firmware_py.control`` imports nothing of the firmware above it."""
from __future__ import annotations

import ast
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
APPS = sorted(p for p in (ROOT / "firmware_py" / "apps").glob("*.py") if p.name != "__init__.py")
CONTROL = sorted((ROOT / "firmware_py" / "control").glob("*.py"))
ALLOWED_APP = ("firmware_py.app", "firmware_py.params", "firmware_py.control")


def imports(path: Path, package: str) -> list[str]:
    """Absolute names of the modules ``path`` (in ``package``) imports."""
    out = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out += [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[:len(base) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
                out += [mod] if node.module else [f"{mod}.{a.name}" for a in node.names]
            else:
                out.append(node.module)
    return out


def stdlib(name: str) -> bool:
    return name.split(".")[0] in sys.stdlib_module_names or name == "__future__"


@pytest.mark.parametrize("path", APPS, ids=lambda p: p.stem)
def test_an_app_imports_only_app_params_and_control(path):
    bad = [m for m in imports(path, "firmware_py.apps")
           if not stdlib(m) and not any(m == a or m.startswith(a + ".") for a in ALLOWED_APP)]
    assert not bad, f"{path.name} imports {bad}"


@pytest.mark.parametrize("path", CONTROL, ids=lambda p: p.stem)
def test_control_imports_only_params_the_catalogue_and_itself(path):
    allowed = ("firmware_py.control", "firmware_py.params", "bus.messages")
    bad = [m for m in imports(path, "firmware_py.control")
           if not stdlib(m) and not any(m == a or m.startswith(a + ".") for a in allowed)]
    assert not bad, f"control/{path.name} imports {bad}"


def test_the_rule_sees_a_cross_app_import(tmp_path):
    p = tmp_path / "x.py"
    p.write_text("from .lft import WaypointPath\nfrom ..control import drive\nimport math\n")
    assert imports(p, "firmware_py.apps") == ["firmware_py.apps.lft", "firmware_py.control", "math"]
