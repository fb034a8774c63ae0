"""How energy results become JSON, in one place: dataclasses, tuples, numpy scalars and arrays
(msgspec encodes them), and a number that is not finite becomes null (valid JSON has no NaN)."""

from __future__ import annotations

from typing import Any

import msgspec
import numpy as np


def _numpy(o: Any) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise NotImplementedError(f"cannot write a {type(o).__name__} as JSON")


def to_json(obj: Any, indent: int = 0) -> str:
    """``obj`` as one JSON document (``indent`` > 0: pretty-printed)."""
    raw = msgspec.json.encode(obj, enc_hook=_numpy)
    if indent > 0:
        raw = msgspec.json.format(raw, indent=indent)
    return raw.decode()


def plain(obj: Any) -> Any:
    """``obj`` as JSON-ready builtins (dicts, lists, str, int, float, bool, None)."""
    return msgspec.json.decode(msgspec.json.encode(obj, enc_hook=_numpy))


__all__ = ["to_json", "plain"]
