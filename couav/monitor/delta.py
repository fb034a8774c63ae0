"""The live feed's frames: only what changed, as a JSON Merge Patch (RFC 7386).

A page holds the view it was sent; each frame is the patch from the previous view to the current
one (objects merge key by key, ``null`` deletes, anything else replaces), plus the trail points
and energy samples appended since (``MonitorState.appended``). The first frame of a connection is
the patch from nothing: the whole view. Twenty UAVs at 10 Hz then cost a few kB a second instead
of every trail in every frame.
"""

from __future__ import annotations

from typing import Any


def merge_patch(old: Any, new: Any) -> Any:
    """The RFC 7386 patch turning ``old`` into ``new`` (both JSON-like); ``{}`` when equal.

    A ``None`` value in ``new`` cannot be told from a deleted key by the receiver; the page
    reads a missing field as null, so both mean "no value".
    """
    if not isinstance(old, dict) or not isinstance(new, dict):
        return new
    patch: dict[str, Any] = {}
    for k, v in new.items():
        if k not in old:
            if v is not None:
                patch[k] = v
        elif old[k] != v:
            if isinstance(v, dict) and isinstance(old[k], dict):
                sub = merge_patch(old[k], v)
                if sub != {}:
                    patch[k] = sub
            else:
                patch[k] = v
    for k in old:
        if k not in new:
            patch[k] = None
    return patch


def apply_patch(target: Any, patch: Any) -> Any:
    """Apply an RFC 7386 patch (what the page does, here for tests and tools)."""
    if not isinstance(patch, dict):
        return patch
    out = dict(target) if isinstance(target, dict) else {}
    for k, v in patch.items():
        if v is None:
            out.pop(k, None)
        else:
            out[k] = apply_patch(out.get(k), v)
    return out
