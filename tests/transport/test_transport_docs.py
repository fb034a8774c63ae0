"""docs/protocol.md and the task file's JSON schema match the code: what
scripts/protocol_doc.py writes, and every key function documented."""

from __future__ import annotations

import importlib.util
import inspect
from pathlib import Path

from couav.transport import keys

ROOT = Path(__file__).resolve().parents[2]
DOC = ROOT / "docs" / "protocol.md"


def _script():
    spec = importlib.util.spec_from_file_location("protocol_doc", ROOT / "scripts/protocol_doc.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_message_tables_and_task_schema_are_what_the_script_writes():
    script = _script()
    fix = "regenerate them with .venv/bin/python scripts/protocol_doc.py"
    assert DOC.read_text() == script.protocol_text(DOC.read_text()), f"docs/protocol.md: {fix}"
    assert script.TASK_SCHEMA.read_text() == script.task_schema_text(), f"task_schema.json: {fix}"
    assert "#### `Goto` (kind `goto`)" in DOC.read_text()  # the tables are really there


def test_every_key_function_is_documented():
    text = DOC.read_text()
    skip = {
        "validate_uav_id",
        "validate_task_id",
        "validate_step",
        "validate_app",
        "is_valid_uav_id",
    }
    for name, fn in inspect.getmembers(keys, inspect.isfunction):
        if fn.__module__ == keys.__name__ and not name.startswith("_") and name not in skip:
            assert f"{name}(" in text, f"keys.{name} is not in docs/protocol.md"
