"""A GUI-API application in its own process: one panel, inputs, a button that calls back,
overlays."""

from __future__ import annotations

import argparse
import sys

from couav.errors import ValidationError
from couav.monitor.gui_api import GuiApp
from couav.transport import BusConfig


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--connect", type=int, required=True)
    ap.add_argument("--name", default="testapp")
    args = ap.parse_args()
    with GuiApp(
        args.name, title="Test application", bus_config=BusConfig.for_test(None, [args.connect])
    ) as app:
        p = app.panel("setup", "Set-up")
        p.number("count", "Count", value=3, min=1, max=10, step=1)
        p.text("note", "Note", value="hello")

        def mode_changed(values):
            print(f"mode changed to {values['mode']}", flush=True)
            return f"mode is now {values['mode']}"

        p.select("mode", "Mode", ["fast", "careful"], value="careful", on_change=mode_changed)
        p.label("result", "not clicked yet")
        p.table("rows", ["k", "v"], [["a", 1]])
        p.plot(
            "curve", [{"name": "y", "x": [0, 1, 2], "y": [0, 1, 4], "color": "#ffd166"}], xlabel="x"
        )

        @p.button("go", "Go", style="primary")
        def go(values):
            if values.get("note") == "fail":
                raise ValidationError("note must not be 'fail'", path="note")
            n = int(values["count"])
            app.update("result", text=f"clicked with count={n} mode={values['mode']}", level="ok")
            app.points("marks", [(10.0 * i, -10.0) for i in range(n)], label="marks")
            print(f"clicked count={n} mode={values['mode']} note={values['note']}", flush=True)
            return f"made {n} marks"

        app.polygon(
            "area", [(-40, -40), (60, -40), (60, 40), (-40, 40)], label="area", color="#b388ff"
        )
        print("app ready", flush=True)
        app.wait()
    return 0


if __name__ == "__main__":
    sys.exit(main())
