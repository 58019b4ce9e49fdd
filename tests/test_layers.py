"""The layers import downwards: the embedded core stands alone (no simulator, no plotting, no
Foxglove, no application), the drivers import neither the host nor the plant, and the control
law no driver, host or plant."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

CORE_DIR = Path(__file__).resolve().parent.parent / "firmware_host" / "core"
FORBIDDEN = ("sim", "matplotlib", "foxglove", "mcap", "firmware_host.apps",
             "firmware_host.commands")


def _imported(path: Path) -> list[str]:
    names: list[str] = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            names.extend(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module:
            names.append(node.module)
    return names


def _forbidden(name: str) -> bool:
    return any(name == root or name.startswith(root + ".") for root in FORBIDDEN)


def test_no_core_module_imports_the_simulator_plots_or_applications() -> None:
    modules = sorted(CORE_DIR.glob("*.py"))
    assert len(modules) > 10  # the core is here (a moved package would leave this empty)
    for path in modules:
        assert not [name for name in _imported(path) if _forbidden(name)], path


def test_importing_the_whole_core_loads_none_of_them() -> None:
    """Transitively too: through `drivers` and `controller`."""
    names = [f"firmware_host.core.{path.stem}" for path in sorted(CORE_DIR.glob("*.py"))
             if path.stem != "__init__"]
    script = ("import sys\n" + "".join(f"import {name}\n" for name in names)
              + "print(' '.join(sorted(sys.modules)))")
    loaded = subprocess.run([sys.executable, "-c", script], check=True, capture_output=True,
                            text=True).stdout.split()
    assert "firmware_host.core.executive" in loaded
    assert not [name for name in loaded if _forbidden(name)]


def _imports_below(package: str, forbidden: tuple[str, ...]) -> dict[str, list[str]]:
    """Per module of `package` (recursively), the imports of `forbidden` roots it has."""
    root = CORE_DIR.parent.parent / package
    found: dict[str, list[str]] = {}
    for path in sorted(root.rglob("*.py")):
        bad = [name for name in _imported(path)
               if any(name == r or name.startswith(r + ".") for r in forbidden)]
        if bad:
            found[str(path.relative_to(root.parent))] = bad
    return found


def test_the_drivers_import_neither_the_host_nor_the_plant() -> None:
    """A protocol's emulation is named as a "module:function" string (drivers.drives.base)."""
    assert not _imports_below("drivers", ("firmware_host", "sim"))


def test_the_control_law_imports_no_driver_host_or_plant() -> None:
    assert not _imports_below("controller", ("drivers", "firmware_host", "sim"))
