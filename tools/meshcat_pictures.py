"""The README's pictures of the MeshCat views, taken by headless Chromium.

    python tools/meshcat_pictures.py   # docs/meshcat_debug.png, docs/meshcat_inspect.png

``meshcat_debug.png``: the HTML replay of a 6 s SQP run on case I, paused at the
end, with the control panel open (the toggles of the tube, the ellipsoid, the
joints' limits and the indices' chart). ``meshcat_inspect.png``: the live page of
``inspect --meshcat`` at a configuration, the panel open on the joint sliders and
the value sliders. Uses the browser driver of tests/test_visualization.py (Debian's
``chromium``).
"""

from __future__ import annotations

import base64
import shutil
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests"))

from drake_constrained.meshcat_replay import save_replay  # noqa: E402
from drake_constrained.scenario import load_scenario  # noqa: E402
from drake_constrained.systems.inspect_view import InspectView  # noqa: E402
from test_visualization import DevTools, chromium_path, seek_and_render  # noqa: E402

WIDTH, HEIGHT = 1280, 800
OPEN_PANEL = (
    "(() => { viewer.gui.open(); const scene = viewer.scene_tree.folder;"
    " if (scene) scene.open(); viewer.set_dirty(); viewer.render(); return 1; })()"
)


def shoot(devtools: DevTools, url: str, out: Path, seek: float | None) -> None:
    target = devtools.call("Target.createTarget", {"url": url})["targetId"]
    session = devtools.call("Target.attachToTarget", {"targetId": target, "flatten": True})[
        "sessionId"
    ]
    devtools.call(
        "Emulation.setDeviceMetricsOverride",
        {"width": WIDTH, "height": HEIGHT, "deviceScaleFactor": 1, "mobile": False},
        session,
    )
    counts = []
    while len(counts) < 8 or len(set(counts[-8:])) != 1 or counts[-1] <= 0:
        counts.append(
            devtools.call(
                "Runtime.evaluate",
                {
                    "expression": "(() => { if (typeof viewer === 'undefined') return -1;"
                    " let n = 0; viewer.scene.traverse(() => n++); return n; })()",
                    "returnByValue": True,
                },
                session,
            )["result"].get("value", -1)
        )
        time.sleep(0.25)
    if seek is not None:
        devtools.call(
            "Runtime.evaluate", {"expression": seek_and_render(seek), "awaitPromise": True}, session
        )
    devtools.call("Runtime.evaluate", {"expression": OPEN_PANEL}, session)
    time.sleep(1.0)
    if seek is not None:  # again: the panel's animation controls start playing
        devtools.call(
            "Runtime.evaluate", {"expression": seek_and_render(seek), "awaitPromise": True}, session
        )
    png = devtools.call("Page.captureScreenshot", {"format": "png"}, session)["data"]
    out.write_bytes(base64.b64decode(png))
    devtools.call("Target.closeTarget", {"targetId": target})
    print(f"wrote {out}")


def main() -> int:
    executable = chromium_path()
    if executable is None:
        print("chromium not found (apt-get install chromium)", file=sys.stderr)
        return 1
    work = Path(tempfile.mkdtemp(prefix="meshcat-pictures-"))
    scenario = load_scenario("case1", {"duration": 6.0, "controller.kind": "sqp"})
    html = work / "replay.html"
    save_replay(scenario, html)
    case1 = load_scenario("case1")
    view = InspectView(case1.robot, case1.constraint, case1.q0)
    for name, value in zip(
        case1.robot.joint_names, (0.3, -0.4, 1.2, 0.9, -0.7, 0.8, 0.2), strict=True
    ):
        view.meshcat.SetSliderValue(name, value)
    view.update(force=True)
    devtools = DevTools(executable, work / "profile")
    try:
        shoot(devtools, html.as_uri(), REPO / "docs" / "meshcat_debug.png", scenario.duration - 0.5)
        shoot(devtools, view.meshcat.web_url(), REPO / "docs" / "meshcat_inspect.png", None)
    finally:
        devtools.close()
        shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
