"""The document an application sends to declare its panels and map overlays.

One JSON document per application (``couav/monitor/gui/<app>/spec``), replaced
whole on every change and ordered by ``seq``: panels are small, and a whole
document cannot be half-applied. The monitor validates it with
:func:`parse_spec` before the page ever sees it; a bad one is refused with every
problem named, and the application's previous spec stays.

Widget types: ``button``, ``text`` (input), ``number``, ``select``, ``label``
(text panel), ``table``, ``plot``. Overlay types: ``points``, ``line``,
``polygon``; coordinates are ``[east, north]`` metres in the monitor's local
frame, or ``[lat, lon]`` degrees when the overlay says ``"geo": true``.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Mapping
from typing import Any

from couav.errors import Problem, ValidationError, is_number, number_or_problem, number_problem

MAX_SPEC_BYTES = 256 * 1024
MAX_WIDGETS = 200
MAX_ROWS = 500
MAX_POINTS = 5000
WIDGET_ID = re.compile(r"^[A-Za-z][A-Za-z0-9_-]{0,63}$")
COLOR = re.compile(r"^#[0-9a-fA-F]{6}$")
WIDGET_TYPES = ("button", "text", "number", "select", "label", "table", "plot")
OVERLAY_TYPES = ("points", "line", "polygon")
INPUT_TYPES = ("text", "number", "select")


class _Checker:
    def __init__(self) -> None:
        self.problems: list[Problem] = []

    def bad(self, path: str, msg: str) -> None:
        self.problems.append(Problem(path, msg))

    def string(
        self, d: Mapping, key: str, path: str, default: str | None = None, max_len: int = 200
    ) -> str:
        v = d.get(key, default)
        if not isinstance(v, str) or len(v) > max_len:
            self.bad(
                f"{path}.{key}", f"must be a string of at most {max_len} characters, got {_show(v)}"
            )
            return default or ""
        return v

    def number(self, d: Mapping, key: str, path: str, default: float | None = None) -> float | None:
        v = d.get(key, default)
        if v is None:
            return None
        if (why := number_problem(v)) is not None:
            self.bad(f"{path}.{key}", why)
            return default
        return float(v)

    def ident(self, d: Mapping, path: str) -> str:
        v = d.get("id")
        if not isinstance(v, str) or not WIDGET_ID.fullmatch(v):
            self.bad(f"{path}.id", f"must match {WIDGET_ID.pattern}, got {_show(v)}")
            return "?"
        return v

    def color(self, d: Mapping, path: str, default: str) -> str:
        v = d.get("color", default)
        if not isinstance(v, str) or not COLOR.fullmatch(v):
            self.bad(f"{path}.color", f"must be #rrggbb, got {_show(v)}")
            return default
        return v

    def points(self, raw: Any, path: str, geo: bool) -> list[list[float]]:
        if not isinstance(raw, list) or len(raw) > MAX_POINTS:
            self.bad(path, f"must be a list of at most {MAX_POINTS} points")
            return []
        out = []
        for i, p in enumerate(raw):
            ok = isinstance(p, (list, tuple)) and len(p) == 2 and all(map(is_number, p))
            if ok and geo and not (-90 <= p[0] <= 90 and -180 <= p[1] <= 180):
                ok = False
            if not ok:
                self.bad(
                    f"{path}[{i}]",
                    "must be [lat, lon] in degrees" if geo else "must be [east, north] in metres",
                )
                continue
            out.append([float(p[0]), float(p[1])])
        return out


def _show(v: Any) -> str:
    s = repr(v)
    return s if len(s) <= 40 else s[:37] + "..."


def _widget(c: _Checker, w: Any, path: str) -> dict | None:
    if not isinstance(w, Mapping):
        c.bad(path, "must be an object")
        return None
    kind = w.get("type")
    if kind not in WIDGET_TYPES:
        c.bad(f"{path}.type", f"must be one of {', '.join(WIDGET_TYPES)}, got {_show(kind)}")
        return None
    out: dict[str, Any] = {
        "type": kind,
        "id": c.ident(w, path),
        "label": c.string(w, "label", path, ""),
    }
    if kind == "button":
        out["style"] = w.get("style", "normal")
        if out["style"] not in ("normal", "primary", "danger"):
            c.bad(f"{path}.style", "must be normal, primary or danger")
        out["confirm"] = c.string(w, "confirm", path, "", 500)
    elif kind == "text":
        out["value"] = c.string(w, "value", path, "", 2000)
        out["placeholder"] = c.string(w, "placeholder", path, "")
    elif kind == "number":
        out["value"] = c.number(w, "value", path, 0.0)
        for k in ("min", "max", "step"):
            out[k] = c.number(w, k, path)
        lo, hi, v = out["min"], out["max"], out["value"]
        if lo is not None and hi is not None and lo > hi:
            c.bad(f"{path}.min", f"{lo} is above max {hi}")
        elif v is not None and ((lo is not None and v < lo) or (hi is not None and v > hi)):
            c.bad(f"{path}.value", f"{v} is outside [{lo}, {hi}]")
    elif kind == "select":
        opts = w.get("options")
        if (
            not isinstance(opts, list)
            or not opts
            or not all(isinstance(o, str) and len(o) <= 200 for o in opts)
        ):
            c.bad(f"{path}.options", "must be a non-empty list of strings")
            opts = [""]
        out["options"] = opts
        out["value"] = c.string(w, "value", path, opts[0])
        if out["value"] not in opts:
            c.bad(f"{path}.value", f"{_show(out['value'])} is not one of the options")
    elif kind == "label":
        out["text"] = c.string(w, "text", path, "", 20000)
        out["level"] = w.get("level", "info")
        if out["level"] not in ("info", "warning", "critical", "ok"):
            c.bad(f"{path}.level", "must be info, ok, warning or critical")
    elif kind == "table":
        cols = w.get("columns")
        if not isinstance(cols, list) or not cols or not all(isinstance(x, str) for x in cols):
            c.bad(f"{path}.columns", "must be a non-empty list of strings")
            cols = []
        rows = w.get("rows", [])
        if not isinstance(rows, list) or len(rows) > MAX_ROWS:
            c.bad(f"{path}.rows", f"must be a list of at most {MAX_ROWS} rows")
            rows = []
        clean = []
        for i, r in enumerate(rows):
            if not isinstance(r, list) or len(r) != len(cols):
                c.bad(f"{path}.rows[{i}]", f"must be a list of {len(cols)} cells")
                continue
            if not all(x is None or isinstance(x, (str, int, float, bool)) for x in r):
                c.bad(f"{path}.rows[{i}]", "cells must be strings, numbers, booleans or null")
                continue
            clean.append([None if isinstance(x, float) and not math.isfinite(x) else x for x in r])
        out["columns"], out["rows"] = cols, clean
    elif kind == "plot":
        out["xlabel"] = c.string(w, "xlabel", path, "")
        out["ylabel"] = c.string(w, "ylabel", path, "")
        series = w.get("series", [])
        if not isinstance(series, list) or len(series) > 20:
            c.bad(f"{path}.series", "must be a list of at most 20 series")
            series = []
        out["series"] = []
        for i, s in enumerate(series):
            sp = f"{path}.series[{i}]"
            if not isinstance(s, Mapping):
                c.bad(sp, "must be an object {name, x, y}")
                continue
            xs, ys = s.get("x"), s.get("y")
            if not (
                isinstance(xs, list) and isinstance(ys, list) and len(xs) == len(ys) <= MAX_POINTS
            ):
                c.bad(sp, f"x and y must be lists of equal length (at most {MAX_POINTS})")
                continue
            if not all(map(is_number, xs + ys)):
                c.bad(sp, "x and y must be finite numbers")
                continue
            out["series"].append(
                {
                    "name": c.string(s, "name", sp, f"series {i}"),
                    "x": xs,
                    "y": ys,
                    "color": c.color(s, sp, "#4cc9f0"),
                }
            )
    return out


def _overlay(c: _Checker, o: Any, path: str) -> dict | None:
    if not isinstance(o, Mapping):
        c.bad(path, "must be an object")
        return None
    kind = o.get("type")
    if kind not in OVERLAY_TYPES:
        c.bad(f"{path}.type", f"must be one of {', '.join(OVERLAY_TYPES)}, got {_show(kind)}")
        return None
    geo = o.get("geo", False)
    if not isinstance(geo, bool):
        c.bad(f"{path}.geo", "must be true or false")
        geo = False
    pts = c.points(o.get("points", []), f"{path}.points", geo)
    need = {"points": 1, "line": 2, "polygon": 3}[kind]
    if len(pts) < need and not c.problems:
        c.bad(f"{path}.points", f"a {kind} needs at least {need} point{'s' if need > 1 else ''}")
    return {
        "type": kind,
        "id": c.ident(o, path),
        "label": c.string(o, "label", path, ""),
        "geo": geo,
        "points": pts,
        "color": c.color(o, path, "#f72585"),
    }


def parse_spec(raw: bytes | str | Mapping, app: str) -> dict:
    """Validate an application's spec document; :class:`ValidationError` lists every problem."""
    if isinstance(raw, (bytes, bytearray, memoryview)):
        if len(raw) > MAX_SPEC_BYTES:
            raise ValidationError(f"spec of {len(raw)} bytes exceeds {MAX_SPEC_BYTES}")
        try:
            raw = json.loads(bytes(raw).decode("utf-8"))
        except (UnicodeDecodeError, json.JSONDecodeError) as e:
            raise ValidationError(f"spec is not JSON: {e}") from None
    elif isinstance(raw, str):
        try:
            raw = json.loads(raw)
        except json.JSONDecodeError as e:
            raise ValidationError(f"spec is not JSON: {e}") from None
    if not isinstance(raw, Mapping):
        raise ValidationError("spec must be a JSON object")
    c = _Checker()
    if raw.get("app") != app:
        c.bad("app", f"must be the application's name {app!r}, got {_show(raw.get('app'))}")
    seq = number_or_problem(raw.get("seq", 0), "seq", c.problems, lo=0, integer=True)
    seq = 0 if seq is None else seq
    out: dict[str, Any] = {
        "app": app,
        "seq": seq,
        "title": c.string(raw, "title", "", app),
        "panels": [],
        "overlays": [],
    }
    panels = raw.get("panels", [])
    if not isinstance(panels, list) or len(panels) > 20:
        c.bad("panels", "must be a list of at most 20 panels")
        panels = []
    n_widgets = 0
    ids: set[str] = set()
    for i, p in enumerate(panels):
        pp = f"panels[{i}]"
        if not isinstance(p, Mapping):
            c.bad(pp, "must be an object")
            continue
        widgets = p.get("widgets", [])
        if not isinstance(widgets, list):
            c.bad(f"{pp}.widgets", "must be a list")
            widgets = []
        n_widgets += len(widgets)
        panel = {"id": c.ident(p, pp), "title": c.string(p, "title", pp, ""), "widgets": []}
        for j, w in enumerate(widgets):
            got = _widget(c, w, f"{pp}.widgets[{j}]")
            if got is None:
                continue
            if got["id"] in ids:
                c.bad(f"{pp}.widgets[{j}].id", f"{got['id']!r} is used twice")
            ids.add(got["id"])
            panel["widgets"].append(got)
        out["panels"].append(panel)
    if n_widgets > MAX_WIDGETS:
        c.bad("panels", f"{n_widgets} widgets, at most {MAX_WIDGETS} allowed")
    overlays = raw.get("overlays", [])
    if not isinstance(overlays, list) or len(overlays) > 100:
        c.bad("overlays", "must be a list of at most 100 overlays")
        overlays = []
    for i, o in enumerate(overlays):
        got = _overlay(c, o, f"overlays[{i}]")
        if got is not None:
            out["overlays"].append(got)
    if c.problems:
        raise ValidationError(c.problems)
    return out


def input_ids(spec: Mapping) -> set[str]:
    """Ids of the widgets whose values an event may carry."""
    return {
        w["id"] for p in spec.get("panels", []) for w in p["widgets"] if w["type"] in INPUT_TYPES
    }


def widget(spec: Mapping, widget_id: str) -> dict | None:
    for p in spec.get("panels", []):
        for w in p["widgets"]:
            if w["id"] == widget_id:
                return w
    return None


def coerce_values(spec: Mapping, values: Mapping) -> dict[str, Any]:
    """The operator's input values, checked against their widgets (every problem named)."""
    problems: list[Problem] = []
    out: dict[str, Any] = {}
    for wid, v in values.items():
        w = widget(spec, wid) if isinstance(wid, str) else None
        if w is None or w["type"] not in INPUT_TYPES:
            continue  # not an input of this application: ignored
        if w["type"] == "number":
            try:
                f = float(v)
            except (TypeError, ValueError):
                problems.append(Problem(wid, f"{w['label'] or wid}: {_show(v)} is not a number"))
                continue
            lo, hi = w.get("min"), w.get("max")
            why = number_problem(
                f, lo=-math.inf if lo is None else lo, hi=math.inf if hi is None else hi
            )
            if why is not None:
                problems.append(Problem(wid, f"{w['label'] or wid}: {why}"))
                continue
            out[wid] = f
        elif w["type"] == "select":
            if v not in w["options"]:
                problems.append(
                    Problem(wid, f"{w['label'] or wid}: {_show(v)} is not one of the options")
                )
                continue
            out[wid] = v
        else:
            if not isinstance(v, str) or len(v) > 2000:
                problems.append(
                    Problem(wid, f"{w['label'] or wid}: must be text of at most 2000 characters")
                )
                continue
            out[wid] = v
    if problems:
        raise ValidationError(problems)
    return out
