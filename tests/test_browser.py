"""The real headset page in headless Chromium, an emulated Quest 3 (IWER), real WebRTC
to the server on the simulated Spot."""

import time

import numpy as np
import pytest
from helpers import grip_until_engaged, local_config, only_session, relaxed_control, wait_for

from teleop_clients.browser_operator import BrowserOperator, available
from teleop_server.serve import ServerThread
from teleop_webrtc.aiortc_defaults import PLAYOUT_DELAY_URI

HAND0 = [0.2, 1.2, -0.4]

if available():
    raise RuntimeError(f"the browser tests need Chromium and the page's npm packages: {available()}")


@pytest.fixture(scope="module")
def server():
    # The emulated headset renders on the same two cores as the server and the sim: its
    # heartbeats come late more often than a Quest's, so the robot holds after 1.5 s here.
    with ServerThread(local_config(control=relaxed_control(heartbeat_timeout=1.5))) as srv:
        yield srv


@pytest.fixture
def browser(tmp_path):
    with BrowserOperator(log_path=tmp_path / "browser.log") as b:
        yield b


def move_like_a_person(browser, server, frm, to, seconds: float, steps: int = 20) -> None:
    """Move the controller in a straight line, holding still while the HUD shows a pause
    (stale video on a loaded machine: what the hand does then is dropped by design)."""
    start = np.asarray(frm, float)
    control = server.runtime.control
    for k in range(1, steps + 1):
        wait_for(lambda: control.hold_reason is None, 5)
        p = start + (np.asarray(to, float) - start) * k / steps
        browser.controller(hand="right", position=p.tolist())
        browser.sleep(ms=int(1000 * seconds / steps))


# Pixels the desktop fallback's ghost overlay has drawn.
GHOST_OVERLAY_PIXELS = """(() => {
  const c = document.getElementById('ghost-overlay');
  const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
  let n = 0;
  for (let i = 3; i < d.length; i += 4) if (d[i] > 0) n++;
  return n;
})()"""


def url(server, **query):
    extra = "".join(f"&{k}={v}" for k, v in query.items())
    return f"{server.url}/?token={server.config.token}{extra}"


def test_headset_sees_the_stream_on_both_domes_and_moves_the_arm(server, browser, tmp_path):
    robot = server.runtime.robot
    browser.open(url=url(server))
    s = browser.wait_video(frames=15)
    assert s["link"] == "connected"
    first = s["stats"]["lastMarker"]
    # The Spot with arm can do it all: the page offers the arm (a ROS 2 base without one is
    # test_ros2_robot.py's).
    assert wait_for(lambda: browser.eval(expr="teleop.capabilities")["value"] is not None, 10)
    assert browser.eval(expr="teleop.capabilities")["value"] == {"arm": True, "gripper": True, "doors": True}
    s = browser.enter_vr()
    assert s["inXR"] and s["xrFrames"] > 5
    # Decoded video content, per eye: the lab, not a blank or frozen frame.
    v = s["video"]
    assert (v["width"], v["height"]) == (960, 480)
    for eye in ("left", "right"):
        assert v[eye]["mean"] > 30 and v[eye]["std"] > 8, v
    assert wait_for(lambda: browser.state()["stats"]["lastMarker"] > first, 10), (
        "the frame numbers read from the video must advance"
    )
    # The emulated eyes render the domes: the XR canvas shows the lab too.
    browser.screenshot(path=str(tmp_path / "eyes.png"), selector="#xr-canvas")
    import cv2

    img = cv2.imread(str(tmp_path / "eyes.png"), cv2.IMREAD_GRAYSCALE)
    h, w = img.shape
    for half in (img[:, : w // 2], img[:, w // 2 :]):
        assert half.std() > 8 and half.mean() > 30
    # Grip, move the controller 12 cm right and 8 cm forward, hold, release.
    browser.controller(hand="right", position=HAND0, quaternion=[0, 0, 0, 1])
    browser.sleep(ms=500)
    start = robot.tool_position()
    grip_until_engaged(browser, server)
    browser.sleep(ms=300)
    held = robot.tool_position()
    target = np.array([HAND0[0] + 0.12, HAND0[1], HAND0[2] - 0.08])
    move_like_a_person(browser, server, HAND0, target, seconds=2.0)
    expected = start + np.array([0.08, -0.12, 0.0])  # robot faces +x: XR right = -y, XR forward = +x
    # The arm gets there and rests (physics lags the wall clock under load). A pause or a
    # late pose on a loaded machine drops some of the hand's motion by design: then the
    # operator, watching, moves the hand on by what is missing, at most twice.
    hand = target.copy()
    for _ in range(3):
        wait_for(lambda: np.linalg.norm(robot.tool_position() - expected) < 0.01, 6)
        wait_for(lambda: float(np.abs(robot.state().arm_dq).max()) < 0.01, 5)
        missing = expected - robot.tool_position()
        if np.linalg.norm(missing) < 0.015:
            break
        step = np.array([-missing[1], missing[2], -missing[0]])  # robot -> XR axes (facing +x)
        move_like_a_person(browser, server, hand, hand + step, seconds=1.0, steps=10)
        hand = hand + step
    # Let go once the arm has come to rest, as an operator would (a busy machine's arm may
    # still be closing its last millimetres, which it then finishes at its own pace).
    wait_for(lambda: float(np.abs(robot.state().arm_dq).max()) < 0.003, 5)
    end = robot.tool_position()
    # The hand went about where the tool did (the scale itself is held in test_ik.py): no
    # further than 2.5 times, whatever a loaded machine dropped.
    assert np.linalg.norm(hand - HAND0) < 2.5 * np.linalg.norm(target - HAND0), hand
    browser.controller(hand="right", buttons={"squeeze": 0})
    browser.sleep(ms=400)
    browser.move(hand="right", to=list(HAND0), seconds=0.5)
    browser.sleep(ms=500)
    after = robot.tool_position()
    assert np.linalg.norm(held - start) < 0.005, "pressing the grip must not move the arm"
    assert np.linalg.norm(end - expected) < 0.02, f"tool at {end}, expected {expected}"
    # Released, the arm does not follow the hand back (14 cm); it may finish braking the
    # last millimetres of its own move (up to 7 mm, onward, seen on a busy machine).
    back = (start - end) / np.linalg.norm(start - end)
    followed, settled = float(np.dot(after - end, back)), float(np.linalg.norm(after - end))
    moved = f"released: the arm moved {1e3 * settled:.1f} mm, {1e3 * followed:.1f} of it back"
    assert followed < 0.005 and settled < 0.01, moved
    sess = only_session(server.runtime)
    # Chromium accepted the zero playout delay the server asks for.
    assert PLAYOUT_DELAY_URI in sess.pc.remoteDescription.sdp
    # Every message the page sent was valid; on a loaded CPU a few arrive too late to use.
    invalid = {k: n for k, n in sess.rejected.items() if k not in ("pose: late", "pose: stale (older than the newest)")}
    assert sess.received["pose"] > 20 and not invalid, invalid
    assert sess.rejected.total < 0.1 * sess.received["pose"]
    # Chromium sends transport-wide feedback and no REMB: the sender keeps the estimate
    # from it. What arrives of a picture that needs few bits is the picture's, not the
    # link's: the rate is kept for the moment it moves (it falls only where the encoder
    # fills it), and the page decodes what the picture needs, not the target's worth. A
    # moment the encoder filled (the arm's move, a keyframe) may bring it to 1.5 times what
    # got through then; a still picture never drags it toward the minimum.
    assert sess.rate.queue_probe is not None and not sess.rate.remb_seen
    sent_bps, video = sess.link["sent_kbps"] * 1e3, server.config.video
    target = sess.rate.target
    assert target >= 2 * video.bitrate_min or sent_bps >= 0.6 * target, (target, sess.link)
    assert sess.link["fps"] == video.fps and sess.link["scale"] == 1.0, sess.link  # a perfect link: the full picture


def test_desktop_fallback_shows_the_video_and_drives_arm_and_base(server, browser):
    robot = server.runtime.robot
    browser.open(url=url(server), xr=False)
    s = browser.wait_video(frames=10)
    assert s["video"]["left"]["std"] > 8
    assert browser.eval(expr="document.getElementById('enter-vr').hidden")["value"] is True
    start = robot.tool_position()
    browser.key(key=" ", action="down")  # grip
    # The hand moves once the arm is engaged, as a person watching the HUD would (on a busy
    # machine the press reaches the server late, and a move before then is lost to the clutch).
    assert wait_for(lambda: server.runtime.control.engaged, 5), server.runtime.control.hold_reason
    browser.sleep(ms=100)
    t0 = time.monotonic()
    browser.key(key="u", action="down")  # hand up at 0.25 m/s
    browser.sleep(ms=250)
    # While the hand moves, the gripper's ghost is drawn over the flat video, ahead of the arm.
    overlay = browser.eval(expr=GHOST_OVERLAY_PIXELS)["value"]
    ghost = browser.eval(expr="teleop.ghost")["value"]
    # The key is held until the arm has come up 6 cm, as a person watching it would (a
    # starved page moves its hand slower than the key asks, never faster).
    wait_for(lambda: robot.tool_position()[2] - start[2] > 0.06, 8, period=0.05)
    browser.key(key="u", action="up")
    held = time.monotonic() - t0
    browser.sleep(ms=800)
    browser.key(key=" ", action="up")
    up = robot.tool_position()[2] - start[2]
    assert 0.05 < up < 0.25 * held + 0.06, f"tool rose {up:.3f} m in {held:.2f} s of the key"
    assert ghost["on"] and ghost["pose"]["predicted"] and overlay > 20, (overlay, ghost["text"])
    # H turns the ghost off, for this operator, kept in this browser.
    browser.key(key="h")
    assert browser.eval(expr="[teleop.ghost.on, localStorage.getItem('teleop.ghost.operator')]")["value"] == [
        False,
        "off",
    ]
    browser.key(key="h")
    x0 = robot.state().base_pose[0]
    browser.key(key="w", ms=1200)  # base forward
    browser.sleep(ms=800)
    moved = robot.state().base_pose[0] - x0
    assert moved > 0.1, f"base moved {moved:.3f} m"
    # Key up: the base stops (a busy machine's page and physics may take a while to say so).
    stopped = wait_for(lambda: np.allclose(robot.state().base_velocity, 0.0, atol=1e-3), 5)
    assert stopped, f"key up: the base stops (still at {robot.state().base_velocity})"


def test_the_page_reconnects_by_itself_after_the_link_drops(server, browser):
    browser.open(url=url(server), xr=False)
    browser.wait_video(frames=5)
    browser.drop_link()
    assert wait_for(lambda: browser.state()["stats"]["connects"] >= 2, 20), "no reconnect"
    before = browser.state()["stats"]["markersRead"]
    assert wait_for(lambda: browser.state()["stats"]["markersRead"] > before + 5, 20), "no video after reconnect"
    assert wait_for(lambda: len(server.runtime.sessions) == 1, 20), "the dropped session must be cleaned up"


def test_comfort_settings_change_in_vr_drive_nothing_and_persist_for_the_operator(server, browser):
    """Left grip held: the left thumbstick trims the domes' yaw and radius, Y moves the
    eyes apart, a stick press sets where near things meet; the base does not move while
    adjusting; released, the settings are kept for this operator's name and come back
    with the page."""
    robot = server.runtime.robot
    browser.open(url=url(server, name="ana"))
    browser.wait_video(frames=5)
    browser.enter_vr()
    before = browser.eval(expr="window.teleop.comfort")["value"]
    x0 = robot.state().base_pose[0]
    browser.controller(hand="left", buttons={"squeeze": 1})
    browser.sleep(ms=300)
    browser.controller(hand="left", axes=[1.0, -1.0])  # right and forward: yaw trim, dome farther
    browser.sleep(ms=1200)
    browser.controller(hand="left", axes=[0.0, 0.0])
    for button in ("y-button", "thumbstick"):
        browser.controller(hand="left", buttons={button: 1})
        browser.sleep(ms=300)
        browser.controller(hand="left", buttons={button: 0})
        browser.sleep(ms=300)
    adjusted = browser.eval(expr="window.teleop.comfort")["value"]
    assert abs(robot.state().base_pose[0] - x0) < 0.01, "adjusting the comfort settings must not drive the base"
    browser.controller(hand="left", buttons={"squeeze": 0})
    browser.sleep(ms=500)
    assert adjusted["yaw_trim_deg"] > before["yaw_trim_deg"] + 2, adjusted
    assert adjusted["radius_m"] > before["radius_m"] * 1.3, adjusted
    assert adjusted["ipd_offset_mm"] == before["ipd_offset_mm"] + 1 and adjusted["convergence_m"] == 0.5, adjusted
    domes = browser.eval(expr="window.teleop.domes")["value"]
    assert domes[0]["yaw"] < domes[1]["yaw"] and domes[0]["scale"] > 1.3, domes  # turned inward, farther
    assert "meet at 0.5 m" in browser.eval(expr="document.getElementById('hud-comfort').textContent")["value"]
    browser.reload()
    assert browser.eval(expr="window.teleop.comfort")["value"] == adjusted, "kept for ana"
