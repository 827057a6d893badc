"""The gripper's ghost in the real headset page (headless Chromium, an emulated Quest 3):
it moves with the hand in the same XR frame, sits where the camera shows the gripper
once the arm has settled (the wrist's markers found in the decoded video), and stops
where the arm stops at the workspace edge."""

import time

import cv2
import numpy as np
import pytest
from helpers import grip_until_engaged, local_config, relaxed_control, wait_for

from ik.config import load as load_arm_config
from teleop_clients.browser_operator import BrowserOperator, available
from teleop_hardware import description as desc
from teleop_server.serve import ServerThread

HAND0 = [0.2, 1.2, -0.4]

if available():
    raise RuntimeError(f"the browser tests need Chromium and the page's npm packages: {available()}")

# The decoded video's pixels the sim paints the wrist's markers with (sim.model), in the page.
FIND_MARKERS = """(() => {
  const v = document.getElementById('video');
  const c = new OffscreenCanvas(v.videoWidth, v.videoHeight), g = c.getContext('2d', { willReadFrequently: true });
  g.drawImage(v, 0, 0);
  const d = g.getImageData(0, 0, c.width, c.height).data, pts = [];
  for (let i = 0; i < d.length; i += 4) if (d[i] > 120 && d[i + 2] > 120 && d[i + 1] < 90) pts.push(i / 4);
  return { width: c.width, height: c.height, pts };
})()"""


@pytest.fixture(scope="module")
def server():
    with ServerThread(local_config(control=relaxed_control(heartbeat_timeout=1.5))) as srv:
        yield srv


def marker_blobs(found: dict) -> list[np.ndarray]:
    mask = np.zeros((found["height"], found["width"]), np.uint8)
    mask.flat[np.asarray(found["pts"], int)] = 1
    n, _, stats, centres = cv2.connectedComponentsWithStats(mask)
    return [centres[i] for i in range(1, n) if stats[i, cv2.CC_STAT_AREA] >= 8]


def tool_in_body(robot) -> np.ndarray:
    """The sim's tool point in the body frame, from the sim itself (not the page or the IK)."""
    with robot.lock:
        body = robot.model.body(desc.BODY_LINK).id
        r, p = robot.data.xmat[body].reshape(3, 3).copy(), robot.data.xpos[body].copy()
        tool = robot.data.body(desc.TOOL_FRAME).xpos.copy()
    return r.T @ (tool - p)


def arm_at_rest(robot, still_for: float = 0.5, timeout: float = 20.0) -> bool:
    """Until the sim's tool has moved less than 1 mm over `still_for` s of the robot's own
    clock (a busy machine slows the sim, so the wall clock says little)."""
    deadline, seen = time.monotonic() + timeout, []
    while time.monotonic() < deadline:
        seen.append((robot.state().time, tool_in_body(robot)))
        old = [p for t, p in seen if t <= seen[-1][0] - still_for]
        if old and np.linalg.norm(seen[-1][1] - old[-1]) < 0.001:
            return True
        time.sleep(0.05)  # polled on the sim's own clock, which a busy machine slows
    return False


def grip_again_from(browser, server, position) -> None:
    """Let go, bring the hand back to `position` and grip again: what an operator does
    when a pause (stale video, a server too busy) dropped what the hand just did."""
    browser.controller(hand="right", buttons={"squeeze": 0})
    assert wait_for(lambda: not server.runtime.control.engaged, 5), "the grip let go"
    browser.controller(hand="right", position=position)
    browser.sleep(ms=300)
    grip_until_engaged(browser, server)
    assert wait_for(lambda: (ghost(browser)["server"] or {}).get("engaged"), 5, period=0.2), "the preview says engaged"


def ghost(browser) -> dict:
    return browser.eval(expr="teleop.ghost")["value"]


def test_the_ghost_leads_the_arm_lands_on_the_video_and_stops_at_the_workspace_edge(server, tmp_path):
    robot = server.runtime.robot
    with BrowserOperator(log_path=tmp_path / "browser.log") as b:
        b.open(url=f"{server.url}/?token={server.config.token}")
        b.wait_video(frames=15)
        b.enter_vr()
        b.controller(hand="right", position=HAND0, quaternion=[0, 0, 0, 1])
        b.sleep(ms=500)
        grip_until_engaged(b, server)
        assert wait_for(lambda: (ghost(b)["server"] or {}).get("engaged"), 5, period=0.2), "the preview says engaged"
        control = server.runtime.control

        # A 10 cm step of the controller (right: the robot's -y): the ghost moves 10 cm in
        # the scene in the XR frame that first sees the hand there, long before the arm.
        for attempt in range(1, 4):
            pauses = control.pauses
            g0 = ghost(b)
            assert g0["on"] and g0["pose"]["predicted"]
            start_world = np.asarray(g0["frames"][-1]["world"])
            b.controller(hand="right", position=[HAND0[0] + 0.10, HAND0[1], HAND0[2]])
            arm_before = tool_in_body(robot)
            b.sleep(ms=150)
            g1 = ghost(b)
            frames = g1["frames"]
            seen = next(i for i, f in enumerate(frames) if f["hand"] and f["hand"][0] > HAND0[0] + 0.095)
            moved = [np.linalg.norm(np.asarray(f["world"]) - start_world) for f in frames[seen : seen + 2]]
            # The XR frame that sees the hand there, or (a loaded page) the one after it.
            jumped = next((seen + i for i, m in enumerate(moved) if abs(m - 0.10) < 0.003), None)
            stepped = jumped is not None
            if stepped or control.pauses == pauses or attempt == 3:
                break
            grip_again_from(b, server, HAND0)  # a pause dropped the step: as an operator would
        b.screenshot(path=str(tmp_path / "ghost_ahead.png"), selector="#xr-canvas")
        assert stepped, (moved, frames[seen - 1 : seen + 2], f"{control.pauses - pauses} pauses")
        assert frames[jumped]["opacity"] > 0.3, ("ahead of the picture, the ghost is clearly drawn", frames[jumped])

        # The arm settles; the ghost and the gripper the video shows agree within 1 cm.
        expected = arm_before + np.array([0.0, -0.10, 0.0])
        wait_for(lambda: np.linalg.norm(tool_in_body(robot) - expected) < 0.005, 10)
        assert arm_at_rest(robot), "the arm comes to rest"
        b.sleep(ms=800)  # the newest frame, decoded
        # A busy machine's link may have the ladder send a smaller picture; the full one shows
        # the markers with more pixels (the check below scales either way).
        wait_for(lambda: b.eval(expr="teleop.videoStats().width === teleop.link.videoInfo.width")["value"], 10)
        g2 = ghost(b)
        assert np.linalg.norm(np.asarray(g2["pose"]["p"]) - tool_in_body(robot)) < 0.01
        found = b.eval(expr=FIND_MARKERS)["value"]
        info = b.eval(expr="teleop.link.videoInfo")["value"]
        k = found["width"] / info["width"]  # the video may come scaled down
        blobs = marker_blobs(found)
        assert len(blobs) >= 2, f"the wrist's markers must show in the video: {blobs}"
        mount = info["mount"]
        p, r = np.asarray(g2["pose"]["p"]), np.asarray(g2["pose"]["r"])
        errors = []
        for blob in blobs:
            eye = 0 if blob[0] < found["width"] / 2 else 1
            candidates = [
                (np.linalg.norm(np.asarray(px[eye]) * k - blob), m)
                for px, m in zip(g2["markers_px"], desc.GRIPPER_MARKERS)
                if px[eye] is not None
            ]
            px_error, marker = min(candidates, key=lambda c: c[0])
            lens = info["lens"] if eye == 0 else info["lens_right"]
            distance = np.linalg.norm(p + r @ np.asarray(marker) - np.asarray(mount["left" if eye == 0 else "right"]))
            errors.append(px_error / (lens["focal"] * k) * distance)
        assert max(errors) < 0.01, f"ghost vs video: {np.round(np.asarray(errors) * 1000, 1)} mm"
        assert {0 if x[0] < found["width"] / 2 else 1 for x in blobs} == {0, 1}, "seen in both eyes"

        # Far forward, past the reach: the ghost stops at the workspace edge at once, the
        # HUD says why, and once the arm has stopped the ghost is where it stopped.
        near = [HAND0[0] + 0.10, HAND0[1], HAND0[2]]
        ws = load_arm_config().workspace

        def stopped_at_the_edge() -> bool:
            g = ghost(b)
            return not g["pose"]["predicted"] and "workspace edge" in g["text"]

        for attempt in range(1, 4):
            pauses = control.pauses
            b.controller(hand="right", position=[near[0], near[1], near[2] - 0.8])
            b.sleep(ms=300)
            # Every frame that predicted the hand there (not those of a pause the server
            # said it held in) drew the ghost on the reach, clamped.
            far = [f for f in ghost(b)["frames"] if f["hand"] and f["hand"][2] < near[2] - 0.75]
            assert far, "the page saw the hand far forward"
            for f in far:
                if f["predicted"]:
                    assert f["clamp"] == "beyond reach", f
                    assert np.linalg.norm(np.asarray(f["ghost"]) - ws["shoulder"]) <= ws["reach"] + 1e-4  # as sent
            assert arm_at_rest(robot), "the arm comes to rest at the edge"
            # Once the server says the arm has stopped there, the page's next XR frame shows
            # it. A pause on a busy machine (stale video) says "holding" meanwhile and drops
            # what the hand did: the operator lets go, comes back and pushes again.
            edge = wait_for(stopped_at_the_edge, 20, period=0.3)  # gently: each look costs the page
            if edge or control.pauses == pauses or attempt == 3:
                break
            grip_again_from(b, server, near)
        assert edge, (ghost(b)["text"], f"{control.pauses - pauses} pauses")
        g4 = ghost(b)
        stopped = tool_in_body(robot)
        said = {k: g4["server"][k] for k in ("engaged", "why", "settled", "target")}
        assert np.linalg.norm(np.asarray(g4["pose"]["p"]) - stopped) < 0.01, (g4["pose"], stopped, said)
        b.controller(hand="right", buttons={"squeeze": 0})
