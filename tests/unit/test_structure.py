"""tools/check-structure over ecu/: no import cycle, no function over 60 lines in the runtime
and the simulator (issue 12), and the check itself finds both kinds of problem."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def _tool():
    spec = importlib.util.spec_from_loader(
        "check_structure", importlib.machinery.SourceFileLoader(
            "check_structure", str(ROOT / "tools" / "check-structure")))
    mod = importlib.util.module_from_spec(spec)
    sys.modules["check_structure"] = mod
    spec.loader.exec_module(mod)
    return mod


def test_ecu_has_no_import_cycle_and_no_long_function():
    assert _tool().check(ROOT) == []


def test_check_finds_a_cycle_and_a_long_function(tmp_path):
    tool = _tool()
    (tmp_path / "ecu" / "sim").mkdir(parents=True)
    (tmp_path / "ecu" / "__init__.py").write_text("")
    (tmp_path / "ecu" / "sim" / "__init__.py").write_text("")
    (tmp_path / "ecu" / "a.py").write_text("import ecu.b\n")
    (tmp_path / "ecu" / "b.py").write_text("def f():\n    from ecu import a\n")
    body = "\n".join(f"        x{i} = {i}" for i in range(60))
    (tmp_path / "ecu" / "runtime.py").write_text(f"class R:\n    def step(self):\n{body}\n")
    (tmp_path / "ecu" / "sim" / "simulator.py").write_text("def ok():\n    pass\n")
    problems = tool.check(tmp_path)
    assert problems == ["import cycle: ecu.a <-> ecu.b",
                        "ecu/runtime.py:2: R.step is 61 lines (max 60)"]
