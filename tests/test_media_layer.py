"""The compositor path: a VR180 stream shown as a stereo equirect media layer where the
browser has WebXR layers (here Meta's webxr-layers-polyfill over IWER in headless
Chromium), the domes where it has none. The camera's picture says which way is up and
which eye got which half (`quadrant_camera.py`), and the headset's picture is read back
as the emulated headset shows it."""

import base64

import cv2
import numpy as np
import pytest
from helpers import local_config, wait_for
from quadrant_camera import BLUE, GREEN, RED, WHITE, QuadrantCamera

from teleop_clients.browser_operator import BrowserOperator, available
from teleop_hardware import registry
from teleop_server.serve import ServerThread

if available():
    raise RuntimeError(f"the browser tests need Chromium and the page's npm packages: {available()}")

# Where in the headset's picture (fractions of its width and height) each eye shows what,
# clear of the HUD (centred, below the line of sight): the left eye's sky and floor, the
# right eye's left and right.
EXPECTED = [((0.15, 0.15), RED), ((0.10, 0.85), BLUE), ((0.55, 0.15), GREEN), ((0.95, 0.15), WHITE)]
HUD = (0.25, 0.65)  # inside the left eye's HUD panel


@pytest.fixture(scope="module")
def server():
    registry.register(registry.CAMERA, "quadrants", QuadrantCamera)
    config = local_config(eye_size=240, camera="quadrants")
    config.video.projection = "vr180"
    try:
        with ServerThread(config) as srv:
            yield srv
    finally:
        registry.unregister(registry.CAMERA, "quadrants")


def headset_picture(browser, path) -> np.ndarray:
    """The emulated headset's canvas as shown (after the layers are composited), RGB."""
    browser.screenshot(path=str(path), selector="#xr-canvas")
    return cv2.cvtColor(cv2.imread(str(path)), cv2.COLOR_BGR2RGB)


def colour_at(picture: np.ndarray, where: tuple[float, float]) -> np.ndarray:
    h, w = picture.shape[:2]
    x, y = int(where[0] * w), int(where[1] * h)
    return picture[y - 3 : y + 4, x - 3 : x + 4].reshape(-1, 3).mean(axis=0)


def assert_quadrants(picture: np.ndarray) -> None:
    for where, colour in EXPECTED:
        seen = colour_at(picture, where)
        assert np.abs(seen - colour).max() < 45, (where, colour, seen.round())


def enter(browser, server, layers: bool, query: dict | None = None):
    extra = "".join(f"&{k}={v}" for k, v in (query or {}).items())
    browser.open(url=f"{server.url}/?token={server.config.token}{extra}", layers=layers)
    browser.wait_video(frames=10)
    browser.enter_vr()
    wait_for(lambda: browser.eval(expr="window.teleop.xrFrames")["value"] > 30, 20)


def test_a_vr180_stream_is_a_stereo_media_layer_with_the_hud_drawn_over_it(server, tmp_path):
    with BrowserOperator(log_path=tmp_path / "browser.log") as browser:
        enter(browser, server, layers=True)
        state = browser.eval(expr="[window.teleop.videoPath, window.teleop.domesShown]")["value"]
        assert state == ["media-layer", False], state  # the compositor draws the video, not the domes
        picture = headset_picture(browser, tmp_path / "layer.png")
        # The domes are hidden: what shows is the layer's, the right way up and each eye its half.
        assert_quadrants(picture)
        # The page's own layer (the HUD) is drawn over the video, not under it or instead of it.
        seen = colour_at(picture, HUD)
        assert seen.max() < 0.8 * BLUE[2] and not np.allclose(seen, 0, atol=5), seen.round()
        # The page's own picture of the eyes (the bench's ghost picture) is taken once the
        # layers are drawn: it shows the video too.
        url = browser.eval(expr="window.teleop.ghostSnapshot(0)")["value"]
        png = np.frombuffer(base64.b64decode(url.split(",", 1)[1]), np.uint8)
        assert_quadrants(cv2.cvtColor(cv2.imdecode(png, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB))


def test_without_layers_or_asked_not_to_the_domes_draw_the_vr180_stream_alike(server, tmp_path):
    for layers, query, why in ((False, {}, "no WebXR layers"), (True, {"layers": "off"}, "layers off")):
        with BrowserOperator(log_path=tmp_path / "browser.log") as browser:
            enter(browser, server, layers, query)
            state = browser.eval(expr="[window.teleop.videoPath, window.teleop.domesShown]")["value"]
            assert state == ["domes", True], (layers, state)
            assert why in browser.eval(expr="window.teleop.hud.state.notice")["value"]
            assert_quadrants(headset_picture(browser, tmp_path / f"domes-{layers}.png"))
