"""Task files, in both formats: the one place a task document is read from or written to disk.

A task file is JSON or YAML, in couav's format (:mod:`couav.swarm.task`) or the original CoUAV
platform's (:mod:`couav.swarm.legacy`, a bare list of actions with ``Action_type``); whichever
it is, :func:`load_task` gives a checked :class:`~couav.swarm.task.Task` and
:func:`validate_file` every problem, an old file's named with its own keys
(``actions[60].Step``). :func:`convert_file` writes an old file in couav's format.
"""

from __future__ import annotations

import json
from pathlib import Path, PurePath

import yaml

from couav.errors import Problem, ValidationError
from couav.swarm.legacy import convert_legacy, is_legacy, legacy_to_document, to_legacy_path
from couav.swarm.task import Task
from couav.swarm.validate import check_task, problems_of


def read_document(path: str | Path) -> object:
    """Load a JSON or YAML file (by extension; YAML also reads JSON) into plain data."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ValidationError(f"no such file: {p}") from None
    except (OSError, UnicodeDecodeError) as e:
        raise ValidationError(f"cannot read {p}: {e}") from None
    return parse_document(text, str(p))


def parse_document(text: str, name: str) -> object:
    """JSON or YAML text (by the extension of ``name``; YAML also reads JSON) into plain data."""
    try:
        if PurePath(name).suffix.lower() == ".json":
            return json.loads(text)
        return yaml.safe_load(text)
    except json.JSONDecodeError as e:
        raise ValidationError(
            f"{name}: not valid JSON: {e.msg} at line {e.lineno} column {e.colno}"
        ) from None
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        where = f" at line {mark.line + 1} column {mark.column + 1}" if mark else ""
        raise ValidationError(
            f"{name}: not valid YAML{where}: {getattr(e, 'problem', e)}"
        ) from None


def dump_task(task: Task, path: str | Path) -> Path:
    """Write a task as JSON or YAML (by extension), in the documented format."""
    p = Path(path)
    doc = task.to_dict()
    if p.suffix.lower() in (".yaml", ".yml"):
        text = yaml.safe_dump(doc, sort_keys=False)
    else:
        text = json.dumps(doc, indent=2) + "\n"
    tmp = p.with_name(p.name + ".tmp")
    tmp.write_text(text, encoding="utf-8")
    tmp.replace(p)
    return p


def couav_document(doc: object) -> object:
    """``doc`` in couav's format (an original platform's file converted; its own problems raised
    as :class:`ValidationError`)."""
    return legacy_to_document(doc) if is_legacy(doc) else doc


def load_task(path: str | Path, policy: str | None = None) -> Task:
    """Read and check a task file (JSON or YAML; the original platform's format too)."""
    return check_task(couav_document(read_document(path)), policy)


def legacy_problems(doc: object, **kw) -> list[Problem]:
    """Every problem of an old task file: its own format's, then couav's rules on the converted
    task (one action to one action, so indexes are the old file's), named with the old keys."""
    new, problems = convert_legacy(doc, **kw)
    if problems:
        return problems
    return [Problem(to_legacy_path(p.path), p.message) for p in problems_of(new)]


def validate_file(path: str | Path) -> list[Problem]:
    """Every problem of a task file, new format or the original platform's (old key names)."""
    doc = read_document(path)
    return legacy_problems(doc) if is_legacy(doc) else problems_of(doc)


def convert_file(src: str | Path, dst: str | Path, **kw) -> Task:
    """Convert an old task file to a checked couav task file (JSON or YAML by ``dst``'s
    extension). Nothing is written unless the converted task passes every check."""
    doc = read_document(src)
    kw.setdefault("name", Path(src).stem)
    if not is_legacy(doc):
        raise ValidationError(
            f"{src} is not an original CoUAV task file (a JSON list of actions with Action_type, "
            "CID, Step, Sync)"
        )
    problems = legacy_problems(doc, **kw)
    if problems:
        raise ValidationError(problems)
    task = check_task(legacy_to_document(doc, **kw))
    dump_task(task, dst)
    return task
