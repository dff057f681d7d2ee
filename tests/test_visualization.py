"""The Meshcat view: it builds for every loop and constraint kind, and its saved
replay draws the arm in a real browser (headless Chromium, driven over the DevTools
protocol on a pipe, so the test waits for the scene instead of guessing a time).

The browser test fails, not skips, when Chromium is missing, unless
``DRAKE_CONSTRAINED_NO_BROWSER=1`` is set.
"""

from __future__ import annotations

import base64
import io
import json
import os
import re
import select
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest
from pydrake.geometry import Meshcat
from pydrake.systems.analysis import Simulator

from drake_constrained.meshcat_replay import save_replay
from drake_constrained.scenario import load_scenario
from drake_constrained.simulation import build_diagram, simulate
from drake_constrained.systems.visualization import (
    CONSTRAINT_PATH,
    PATH_PATH,
    ROBOT_PREFIX,
    TRACE_PATH,
    add_meshcat,
)

REPO = Path(__file__).resolve().parents[1]
ARTIFACTS = REPO / "test-artifacts" / "visualization"
CHROMIUM_FLAGS = (
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--window-size=1024,768",
    "--remote-debugging-pipe",
)
WIDTH, HEIGHT = 1024, 768
TRAMPOLINE = (
    "import fcntl, os, sys\n"
    "r, w = (fcntl.fcntl(int(fd), fcntl.F_DUPFD, 10) for fd in sys.argv[1:3])\n"
    "os.dup2(r, 3)\n"
    "os.dup2(w, 4)\n"
    "os.execv(sys.argv[3], sys.argv[3:])\n"
)


@pytest.fixture(scope="module")
def meshcat() -> Meshcat:
    """One Meshcat server for the module (each one holds a port)."""
    return Meshcat()


def short_scenario(**overrides):
    return load_scenario("case1", {"duration": 2.0, **overrides})


# --- building ----------------------------------------------------------------------


@pytest.mark.parametrize("loop", ["ideal", "dynamic", "dynamic-python"])
@pytest.mark.parametrize("kind", ["plane", "point", "body"])
def test_meshcat_extra_builds(meshcat, arm, loop, kind):
    scenario = short_scenario(
        **{"internal_loop.kind": loop, "constraint.kind": kind, "constraint.H": None}
    )
    view = add_meshcat(meshcat)
    built = build_diagram(scenario, arm=arm, extras=[view])
    names = {s.get_name() for s in built.diagram.GetSystems()}
    assert {"meshcat_markers", "scene_graph"} <= names
    # The ideal loop and the dynamic loop (its plant has no SceneGraph) get a
    # geometry-only copy; the dynamic-python loop's plant is reused.
    assert ("theta_to_geometry_pose" in names) == (loop != "dynamic-python")
    assert view.visualizer is not None
    context = built.diagram.CreateDefaultContext()
    built.diagram.ForcedPublish(context)
    assert meshcat.HasPath(f"/drake/{ROBOT_PREFIX}")
    assert meshcat.HasPath(f"{CONSTRAINT_PATH}/point")
    assert meshcat.HasPath(f"{PATH_PATH}/desired")
    assert meshcat.HasPath(f"{CONSTRAINT_PATH}/plane") == (kind == "plane")
    assert meshcat.HasPath(f"{CONSTRAINT_PATH}/anchor") == (kind == "point")
    if kind == "point":
        assert meshcat.HasPath(f"{CONSTRAINT_PATH}/direction_2")  # m = 3 directions


def test_markers_follow_the_run(meshcat, arm):
    view = add_meshcat(meshcat, trace_period=0.25)
    result = simulate(scenario=short_scenario(), arm=arm, extras=[view])
    # One segment per trace period after the first sample: 2 s / 0.25 s.
    assert meshcat.HasPath(f"{TRACE_PATH}/00007")
    assert not meshcat.HasPath(f"{TRACE_PATH}/00008")
    assert result.summary.steps == 200


def _marker_run(built, markers, theta_offset=None):
    """A Simulator of ``built`` (its theta moved by ``theta_offset`` [rad]) and the
    markers' Context in it."""
    simulator = Simulator(built.diagram)
    context = simulator.get_mutable_context()
    if theta_offset is not None:
        loop = built.diagram.GetSubsystemByName("ideal_internal_loop")
        loop.set_integral_value(
            loop.GetMyMutableContextFromRoot(context), built.wiring.problem.q0 + theta_offset
        )
    simulator.Initialize()
    return simulator, markers.GetMyContextFromRoot(context)


def test_two_contexts_interleaved_keep_two_traces(meshcat, arm):
    """The trace is the Context's: two runs of one diagram advanced in turns each
    end with the trace it has alone (its segments, its last point; the debug
    drawings' chart likewise), and a run started again begins a new one."""
    view = add_meshcat(meshcat, trace_period=1 / 16)  # two publish periods
    built = build_diagram(short_scenario(), arm=arm, extras=[view])
    markers, drawings = view.markers, view.drawings
    offset = np.array([0.0, 0.02, 0.0, -0.02, 0.0, 0.02, 0.0])
    alone = []
    for theta_offset in (None, offset):
        simulator, context = _marker_run(built, markers, theta_offset)
        simulator.AdvanceTo(0.375)
        trace = context.get_abstract_state(0).get_value()
        chart = drawings.GetMyContextFromRoot(simulator.get_context())
        alone.append(
            (
                markers.segments(context),
                trace.last_p_WE.copy(),
                drawings.segments(chart),
                chart.get_abstract_state(0).get_value().last_point[1].copy(),
            )
        )
    runs = [_marker_run(built, markers), _marker_run(built, markers, offset)]
    # Each advance of one run publishes samples the other has not reached.
    for i in range(1, 13):
        for simulator, _ in runs:
            simulator.AdvanceTo(i / 32)
    assert alone[0][0] == alone[1][0] == alone[0][2] == alone[1][2] == 6  # 0.375 / (1/16)
    assert not np.array_equal(alone[0][1], alone[1][1])
    assert not np.array_equal(alone[0][3], alone[1][3])  # w_r's chart point
    for (simulator, context), (segments, last, chart_segments, chart_last) in zip(
        runs, alone, strict=True
    ):
        assert markers.segments(context) == segments
        np.testing.assert_array_equal(context.get_abstract_state(0).get_value().last_p_WE, last)
        chart = drawings.GetMyContextFromRoot(simulator.get_context())
        assert drawings.segments(chart) == chart_segments
        np.testing.assert_array_equal(
            chart.get_abstract_state(0).get_value().last_point[1], chart_last
        )
    # A new run of the first Simulator: a new trace, whatever its time.
    simulator, context = runs[0]
    simulator.get_mutable_context().SetTime(0.0)
    simulator.Initialize()
    assert markers.segments(context) == 0
    simulator.AdvanceTo(0.125)
    assert markers.segments(context) == 2
    assert drawings.segments(drawings.GetMyContextFromRoot(simulator.get_context())) == 2


# --- the replay in a browser -------------------------------------------------------


def chromium_path() -> str | None:
    return shutil.which("chromium") or (
        "/usr/bin/chromium" if Path("/usr/bin/chromium").exists() else None
    )


def require_chromium() -> str:
    """Chromium's path; the test fails without it (skips with
    DRAKE_CONSTRAINED_NO_BROWSER=1)."""
    executable = chromium_path()
    if executable is None:
        if os.environ.get("DRAKE_CONSTRAINED_NO_BROWSER") == "1":
            pytest.skip("DRAKE_CONSTRAINED_NO_BROWSER=1 and no chromium")
        pytest.fail(
            "chromium not found: apt-get install -y chromium "
            "(or set DRAKE_CONSTRAINED_NO_BROWSER=1 to skip this test)"
        )
    return executable


class DevTools:
    """Headless Chromium driven through ``--remote-debugging-pipe`` (fds 3 and 4).

    Messages are JSON objects terminated by a NUL byte; replies carry the id of
    the command. Events are read and dropped.
    """

    def __init__(self, executable: str, profile: Path, timeout: float = 60.0):
        to_browser_r, self._to_browser = os.pipe()
        self._from_browser, from_browser_w = os.pipe()
        # A Python trampoline puts the pipe ends on fds 3 and 4 and execs Chromium
        # (no preexec_fn: Drake has threads running; dash cannot redirect fds > 9).
        command = [
            sys.executable,
            "-c",
            TRAMPOLINE,
            str(to_browser_r),
            str(from_browser_w),
            executable,
            *CHROMIUM_FLAGS,
            f"--user-data-dir={profile}",
            "about:blank",
        ]
        self._process = subprocess.Popen(
            command,
            pass_fds=(to_browser_r, from_browser_w),
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        os.close(to_browser_r)
        os.close(from_browser_w)
        self._buffer = b""
        self._next_id = 0
        self.timeout = timeout

    def call(
        self,
        method: str,
        params: dict | None = None,
        session: str | None = None,
        timeout: float | None = None,
    ) -> dict:
        self._next_id += 1
        message = {"id": self._next_id, "method": method, "params": params or {}}
        if session:
            message["sessionId"] = session
        os.write(self._to_browser, json.dumps(message).encode() + b"\0")
        deadline = time.monotonic() + (timeout or self.timeout)
        while True:
            while b"\0" in self._buffer:
                raw, self._buffer = self._buffer.split(b"\0", 1)
                reply = json.loads(raw)
                if reply.get("id") == self._next_id:
                    if "error" in reply:
                        raise RuntimeError(f"{method}: {reply['error']}")
                    return reply["result"]
            left = deadline - time.monotonic()
            if left <= 0:
                raise TimeoutError(f"no reply to {method} within the timeout")
            ready, _, _ = select.select([self._from_browser], [], [], left)
            if ready:
                chunk = os.read(self._from_browser, 1 << 20)
                if not chunk:
                    raise RuntimeError(f"Chromium closed the pipe during {method}")
                self._buffer += chunk

    def close(self):
        try:
            self.call("Browser.close", timeout=10)
        except (RuntimeError, TimeoutError, OSError):
            pass
        try:
            self._process.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self._process.kill()
            self._process.wait()
        os.close(self._to_browser)
        os.close(self._from_browser)


# Counts the objects of the three.js scene, or -1 before the viewer exists.
COUNT_OBJECTS = (
    "(() => { if (typeof viewer === 'undefined') return -1; let n = 0;"
    " viewer.scene.traverse(() => n++); return n; })()"
)


def seek_and_render(seconds: float) -> str:
    """JS that pauses the replay at ``seconds`` and resolves after two frames."""
    return (
        f"(async () => {{ const a = viewer.animator; a.pause(); a.seek({seconds});"
        " viewer.set_dirty(); viewer.render();"
        " for (let i = 0; i < 2; i++) await new Promise(r => requestAnimationFrame(r));"
        " return a.duration; })()"
    )


def screenshot(
    devtools: DevTools, html: Path, seconds: float, probe: str | None = None
) -> tuple[np.ndarray, dict, bytes]:
    """The page of ``html`` rendered with the replay paused at ``seconds``.

    Waits until the three.js scene has stopped growing (the static page decodes
    its embedded commands asynchronously), then until two frames are drawn.
    Returns the RGB image in [0, 1] (HEIGHT, WIDTH, 3), what the page reported
    (``probe``: the value of that JS expression after the seek) and the PNG bytes.
    """
    from PIL import Image

    target = devtools.call("Target.createTarget", {"url": html.as_uri()})["targetId"]
    session = devtools.call("Target.attachToTarget", {"targetId": target, "flatten": True})[
        "sessionId"
    ]
    devtools.call(
        "Emulation.setDeviceMetricsOverride",
        {"width": WIDTH, "height": HEIGHT, "deviceScaleFactor": 1, "mobile": False},
        session,
    )
    start = time.monotonic()
    counts: list[int] = []
    while True:
        value = devtools.call(
            "Runtime.evaluate", {"expression": COUNT_OBJECTS, "returnByValue": True}, session
        )["result"].get("value", -1)
        counts.append(value)
        # Loaded: the count is positive and unchanged over the last second.
        if len(counts) >= 5 and counts[-1] > 0 and len(set(counts[-5:])) == 1:
            break
        if time.monotonic() - start > 60:
            raise TimeoutError(f"the scene never settled: object counts {counts[-10:]}")
        time.sleep(0.25)
    duration = devtools.call(
        "Runtime.evaluate",
        {"expression": seek_and_render(seconds), "awaitPromise": True, "returnByValue": True},
        session,
    )["result"].get("value")
    probed = None
    if probe is not None:
        probed = devtools.call(
            "Runtime.evaluate", {"expression": probe, "returnByValue": True}, session
        )["result"].get("value")
    png = devtools.call("Page.captureScreenshot", {"format": "png"}, session)["data"]
    devtools.call("Target.closeTarget", {"targetId": target})
    image = (
        np.asarray(Image.open(io.BytesIO(base64.b64decode(png))).convert("RGB"), dtype=float)
        / 255.0
    )
    info = {
        "objects": counts[-1],
        "wait_s": time.monotonic() - start,
        "animation_duration_s": duration,
        "probe": probed,
    }
    return image, info, base64.b64decode(png)


def embedded_commands(html: str) -> list[dict]:
    """The Meshcat commands a static page carries (base64 msgpack in data: URLs)."""
    import msgpack

    blobs = re.findall(r'data:application/octet-binary;base64,([A-Za-z0-9+/=]+)"', html)
    return [msgpack.unpackb(base64.b64decode(b), strict_map_key=False) for b in blobs]


def red_pixels(image: np.ndarray) -> int:
    """Pixels of the arm's red links (no other drawn item is red)."""
    r, g, b = image[..., 0], image[..., 1], image[..., 2]
    return int(np.count_nonzero((r > 0.4) & (r - np.maximum(g, b) > 0.25)))


def changed_pixels(image: np.ndarray, background: np.ndarray) -> int:
    """Pixels that differ from the empty scene's by more than 0.1 in some channel."""
    return int(np.count_nonzero(np.abs(image - background).max(axis=-1) > 0.1))


def blue_pixels(image: np.ndarray) -> int:
    """Pixels of the translucent plane patch (and the blue constraint lines)."""
    r, g, b = image[..., 0], image[..., 1], image[..., 2]
    return int(np.count_nonzero((b > 0.45) & (b - r > 0.2) & (b - g > 0.05)))


# The first trace segment's visibility: hidden at the start of the replay, shown
# once the arm has passed it.
TRACE_VISIBLE = (
    "(() => { const t = viewer.scene.getObjectByName('trace');"
    " const s = t && t.getObjectByName('00000'); return s ? s.visible : null;"
    " })()"
)


def test_replay_draws_the_arm_in_a_browser(meshcat, arm):
    executable = require_chromium()
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    scenario = short_scenario()
    html = ARTIFACTS / "replay.html"
    # The arm and the path alone: the drawings of debug_view (test_debug_view.py)
    # would cover part of the red links this test counts.
    result = save_replay(scenario, html, arm=arm, meshcat=meshcat, debug=False)
    assert result.summary.steps == 200
    text = html.read_text(encoding="utf-8")
    assert "<script src=" not in text  # self-contained: three.js and the scene inline
    # The same scene without the arm, and with nothing of ours (the background).
    meshcat.Delete(f"/drake/{ROBOT_PREFIX}")
    no_robot = ARTIFACTS / "replay_no_robot.html"
    no_robot.write_text(meshcat.StaticHtml(), encoding="utf-8")
    for path in (CONSTRAINT_PATH, PATH_PATH, TRACE_PATH, "/drake"):
        meshcat.Delete(path)
    empty = ARTIFACTS / "empty_scene.html"
    empty.write_text(meshcat.StaticHtml(), encoding="utf-8")

    profile = Path(tempfile.mkdtemp(prefix="chromium-", dir=ARTIFACTS))
    devtools = DevTools(executable, profile)
    try:
        end = scenario.duration
        shots = {
            "replay": screenshot(devtools, html, end, TRACE_VISIBLE),
            "replay_start": screenshot(devtools, html, 0.0, TRACE_VISIBLE),
            "replay_no_robot": screenshot(devtools, no_robot, end),
            "empty_scene": screenshot(devtools, empty, end),
        }
    finally:
        devtools.close()
        shutil.rmtree(profile, ignore_errors=True)
    for name, (_, _, png) in shots.items():
        (ARTIFACTS / f"{name}.png").write_bytes(png)
    image, info, _ = shots["replay"]
    background = shots["empty_scene"][0]
    without_arm = shots["replay_no_robot"][0]
    counts = {
        "red": red_pixels(image),
        "red_without_arm": red_pixels(without_arm),
        "changed": changed_pixels(image, background),
        "changed_without_arm": changed_pixels(without_arm, background),
        "blue_without_arm": blue_pixels(without_arm),
        "red_empty": red_pixels(background),
    }
    (ARTIFACTS / "pixel_counts.json").write_text(json.dumps({**counts, **info}, indent=2))
    assert image.shape == (HEIGHT, WIDTH, 3)
    assert info["animation_duration_s"] == pytest.approx(end, abs=0.1)
    # The arm's red links fill a good part of the view, and vanish with the arm.
    assert counts["red"] > 0.005 * WIDTH * HEIGHT, counts
    assert counts["red_without_arm"] < 0.02 * counts["red"], counts
    assert counts["red_empty"] < 0.02 * counts["red"], counts
    # Drawn things differ from the empty scene, more so with the arm.
    assert counts["changed"] > 0.03 * WIDTH * HEIGHT, counts
    assert counts["changed"] > counts["changed_without_arm"] + 0.5 * counts["red"], counts
    # The plane patch is drawn without the arm too.
    assert counts["blue_without_arm"] > 0.005 * WIDTH * HEIGHT, counts
    # The trace is animated: its first segment appears during the replay.
    assert shots["replay_start"][1]["probe"] is False
    assert info["probe"] is True


def test_simulate_command_saves_the_replay(tmp_path, capsys):
    from drake_constrained.cli import run

    html = tmp_path / "replay.html"
    code = run(
        [
            "simulate",
            "--scenario",
            "case1",
            "--duration",
            "0.5",
            "--out",
            str(tmp_path / "out"),
            "--no-plots",
            "--quiet",
            "--html",
            str(html),
            "--meshcat-wait",
            "0",
        ]
    )
    assert code == 0
    out, err = capsys.readouterr()
    assert f"wrote {html}" in out
    assert "Meshcat: http://" in err
    commands = embedded_commands(html.read_text(encoding="utf-8"))
    assert "set_animation" in {c.get("type") for c in commands}  # the recording
    assert (tmp_path / "out" / "summary.json").is_file()


# Link name -> the meshes the viewer holds for it (Drake's tree is
# .../<link>/<model>/<geometry>/mesh): "Mesh:<vertices>" for a loaded file, the
# primitive's name (Cylinder, Box, ...) otherwise, sorted.
MESHES_BY_LINK = (
    "(() => { const out = {}; viewer.scene.traverse(o => { if (!o.isMesh) return;"
    " let p = o; while (p && p.name !== 'baxter_right_arm') p = p.parent;"
    " if (!p || !p.parent) return; const link = p.parent.name;"
    " const what = o.parent && o.parent.name.startsWith('Mesh') ?"
    " 'Mesh:' + o.geometry.attributes.position.count : o.parent.name.replace(/_\\d+$/, '');"
    " (out[link] = out[link] || []).push(what); });"
    " for (const k in out) out[k].sort(); return out; })()"
)


def test_user_model_replay_draws_the_arm_in_a_browser(meshcat, tmp_path):
    """A description as users get it (tests/user_model.py: package name mismatch,
    COLLADA visuals, an STL and a missing mesh, extra joints) replays in the
    browser: its COLLADA links are drawn from the .dae files, the others from the
    stand-ins, and the arm shows as it does from the built-in model."""
    from drake_constrained.scenario_data import from_dict
    from user_model import RED_LINKS, user_scenario, write_user_model

    executable = require_chromium()
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    model = write_user_model(tmp_path)
    scenario = from_dict(user_scenario(model, duration=1.0))
    html = ARTIFACTS / "user_model_replay.html"
    result = save_replay(scenario, html, meshcat=meshcat, debug=False)
    assert result.summary.steps == 100
    commands = embedded_commands(html.read_text(encoding="utf-8"))
    # The COLLADA files travel inside the page (Meshcat's viewer parses them).
    dae = [
        c for c in commands if c.get("type") == "set_object" and "dae" in json.dumps(c, default=str)
    ]
    assert len(dae) >= len(RED_LINKS)
    meshcat.Delete(f"/drake/{ROBOT_PREFIX}")
    no_robot = ARTIFACTS / "user_model_no_robot.html"
    no_robot.write_text(meshcat.StaticHtml(), encoding="utf-8")
    profile = Path(tempfile.mkdtemp(prefix="chromium-", dir=ARTIFACTS))
    devtools = DevTools(executable, profile)
    try:
        shots = {
            "user_model_replay": screenshot(devtools, html, scenario.duration, MESHES_BY_LINK),
            "user_model_no_robot": screenshot(devtools, no_robot, scenario.duration),
        }
    finally:
        devtools.close()
        shutil.rmtree(profile, ignore_errors=True)
    for name, (_, _, png) in shots.items():
        (ARTIFACTS / f"{name}.png").write_bytes(png)
    image, without_arm = shots["user_model_replay"][0], shots["user_model_no_robot"][0]
    counts = {
        "red": red_pixels(image),
        "red_without_arm": red_pixels(without_arm),
        "changed_by_arm": changed_pixels(image, without_arm),
    }
    (ARTIFACTS / "user_model_pixel_counts.json").write_text(json.dumps(counts, indent=2))
    # What the viewer built, per link: the COLLADA boxes as 36-vertex meshes (12
    # triangles, parsed in the page), the STL link as its collision cylinder, the
    # wrist's missing mesh as a stand-in cylinder.
    meshes = shots["user_model_replay"][1]["probe"]
    for link in RED_LINKS:
        assert meshes.get(link) == ["Mesh:36"], meshes
    assert meshes.get("right_lower_shoulder", [])[:1] == ["Cylinder"], meshes
    assert meshes.get("right_wrist") == ["Cylinder"], meshes
    # The red links fill part of the view, and the arm changes much of the picture.
    assert counts["red"] > 0.003 * WIDTH * HEIGHT, counts
    assert counts["red_without_arm"] < 0.05 * counts["red"], counts
    assert counts["changed_by_arm"] > 0.01 * WIDTH * HEIGHT, counts
