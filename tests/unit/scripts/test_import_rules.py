"""scripts/check_imports.py (issue 34): models/ imports nothing from companion/, and the top-level
packages import one another without a cycle."""

from __future__ import annotations

import importlib.util
import subprocess
import sys
from pathlib import Path
from types import ModuleType

import pytest

REPO = Path(__file__).resolve().parents[3]
SCRIPT = REPO / "scripts" / "check_imports.py"


def run_check(root: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, str(SCRIPT), str(root)], capture_output=True, text=True, timeout=60
    )


def write(root: Path, rel: str, text: str) -> None:
    path = root / rel
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)


def test_the_repository_follows_the_rules() -> None:
    result = run_check(REPO)
    assert result.returncode == 0, result.stdout + result.stderr


def test_a_model_importing_companion_inside_a_function_fails_naming_the_file(
    tmp_path: Path,
) -> None:
    write(tmp_path, "companion/__init__.py", "")
    write(tmp_path, "models/__init__.py", "")
    write(tmp_path, "models/ok.py", "from vlfly_common.errors import ModelUnavailable\n")
    write(tmp_path, "models/bad.py", '"""A model."""\n\n\ndef f():\n    from companion import x\n')
    result = run_check(tmp_path)
    assert result.returncode == 1
    assert "models/bad.py:5" in result.stdout and "companion" in result.stdout
    assert "models/ok.py" not in result.stdout


def test_a_package_cycle_is_reported(tmp_path: Path) -> None:
    write(tmp_path, "companion/app.py", "import models.planner\n")
    write(tmp_path, "models/planner.py", "import companion.app\n")
    write(tmp_path, "sitl/run.py", "import companion.app\nimport models.planner\n")
    result = run_check(tmp_path)
    assert result.returncode == 1
    assert "cycle companion -> models -> companion" in result.stdout
    assert "models/planner.py:1" in result.stdout


def test_companion_importing_sitl_fails_even_lazily(tmp_path: Path) -> None:
    write(tmp_path, "sitl/world.py", "import companion.types\n")
    write(tmp_path, "companion/types.py", "")
    write(tmp_path, "companion/demo.py", "def main():\n    import sitl.world\n")
    write(tmp_path, "companion/mission.py", "import sitl.world\n")
    result = run_check(tmp_path)
    assert result.returncode == 1
    assert "companion/mission.py:1" in result.stdout
    assert "companion/demo.py:2" in result.stdout


def test_the_tools_import_every_package_and_none_imports_them(tmp_path: Path) -> None:
    write(tmp_path, "vlfly_tools/cli.py", "import companion.cli\nimport models\nimport sitl\n"
          "import vlfly_common\n")  # fmt: skip
    write(tmp_path, "companion/cli.py", "")
    write(tmp_path, "sitl/eval.py", "from vlfly_tools.route_record import main\n")
    result = run_check(tmp_path)
    assert result.returncode == 1
    assert "sitl/eval.py:1: imports vlfly_tools.route_record" in result.stdout
    assert not any(line.startswith("vlfly_tools/") for line in result.stdout.splitlines())
    assert "cycle sitl -> vlfly_tools -> sitl" in result.stdout


def _script_module(monkeypatch: pytest.MonkeyPatch) -> ModuleType:
    """The script as a module (it is not in a package), registered while the test runs."""
    spec = importlib.util.spec_from_file_location("check_imports", SCRIPT)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    monkeypatch.setitem(sys.modules, "check_imports", module)  # its dataclasses look it up
    spec.loader.exec_module(module)
    return module


def test_the_allow_list_is_empty_and_still_works(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    script = _script_module(monkeypatch)
    assert script.ALLOW_LISTED == ()
    write(tmp_path, "sitl/world.py", "")
    write(tmp_path, "companion/demo.py", "def main():\n    import sitl.world\n")
    write(tmp_path, "companion/gone.py", "")
    monkeypatch.setattr(
        script, "ALLOW_LISTED", (("companion/demo.py", "sitl"), ("companion/gone.py", "sitl"))
    )
    errors, notes = script.check(tmp_path)
    assert errors == []
    assert notes == ["allow-list entry (companion/gone.py, sitl) matches nothing: remove it"]
