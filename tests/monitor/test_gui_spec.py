"""Application specs are checked before the page sees them: every problem, with its path."""

from __future__ import annotations

import pytest

from couav.errors import ValidationError
from couav.monitor.gui_spec import coerce_values, parse_spec

GOOD = {
    "app": "a",
    "seq": 1,
    "title": "A",
    "panels": [
        {
            "id": "p",
            "title": "P",
            "widgets": [
                {"type": "number", "id": "n", "label": "N", "value": 2, "min": 1, "max": 5},
                {"type": "select", "id": "s", "label": "S", "options": ["x", "y"], "value": "y"},
                {"type": "text", "id": "t", "label": "T", "value": ""},
                {"type": "button", "id": "go", "label": "Go"},
            ],
        }
    ],
    "overlays": [
        {"type": "line", "id": "l", "points": [[0, 0], [1, 1]]},
        {"type": "points", "id": "g", "geo": True, "points": [[47.3, 8.5]]},
    ],
}


def test_good_spec_round_trips():
    spec = parse_spec(GOOD, "a")
    assert [w["id"] for w in spec["panels"][0]["widgets"]] == ["n", "s", "t", "go"]
    assert spec["overlays"][1]["geo"] is True


def test_bad_spec_names_every_problem():
    bad = {
        "app": "b",
        "seq": -1,
        "panels": [
            {
                "id": "p",
                "widgets": [
                    {"type": "slider", "id": "x"},
                    {"type": "number", "id": "n", "value": 9, "min": 1, "max": 5},
                    {"type": "select", "id": "n", "options": []},
                    {"type": "button", "id": "1bad", "label": "B"},
                ],
            }
        ],
        "overlays": [
            {"type": "polygon", "id": "poly", "points": [[0, 0], [1, float("nan")]], "color": "red"}
        ],
    }
    with pytest.raises(ValidationError) as e:
        parse_spec(bad, "a")
    paths = [p.path for p in e.value.problems]
    for want in (
        "app",
        "seq",
        "panels[0].widgets[0].type",
        "panels[0].widgets[1].value",
        "panels[0].widgets[2].options",
        "panels[0].widgets[2].id",
        "panels[0].widgets[3].id",
        "overlays[0].points[1]",
        "overlays[0].color",
    ):
        assert want in paths, (want, paths)
    with pytest.raises(ValidationError, match="not JSON"):
        parse_spec(b"\xff\x00", "a")


def test_operator_values_are_checked_against_their_widgets():
    spec = parse_spec(GOOD, "a")
    assert coerce_values(spec, {"n": "3", "s": "x", "t": "hi", "unknown": 1}) == {
        "n": 3.0,
        "s": "x",
        "t": "hi",
    }
    with pytest.raises(ValidationError) as e:
        coerce_values(spec, {"n": 7, "s": "z", "t": 5})
    assert [p.path for p in e.value.problems] == ["n", "s", "t"]
