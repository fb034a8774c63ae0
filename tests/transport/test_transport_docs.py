"""docs/protocol.md matches the code: the generated message tables and every key function."""

from __future__ import annotations

import inspect
from pathlib import Path

from couav.transport import keys
from couav.transport.messages import schema_markdown

DOC = Path(__file__).resolve().parents[2] / "docs" / "protocol.md"


def test_message_tables_are_current():
    text = DOC.read_text()
    begin = text.index("<!-- message tables:")
    begin = text.index("\n", begin) + 1
    end = text.index("<!-- end of message tables -->")
    assert text[begin:end] == schema_markdown(), (
        "docs/protocol.md is stale: regenerate its message tables with "
        ".venv/bin/python -c 'from couav.transport.messages import update_doc; update_doc()'"
    )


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
