"""The readability probe: the label board is where the probe looks for it in the sim's
picture, and a known loss of sharpness gives a larger smallest-legible stroke."""

import cv2
import numpy as np
import pytest

from sim import label_board
from teleop_benchmarks import readability


@pytest.fixture(scope="module")
def start_picture():
    """The left eye's luma at the robot's start, rendered by the sim, and its lens."""
    from sim.camera import SimStereoCamera
    from sim.robot import SimRobot
    from teleop_hardware import description as desc

    robot = SimRobot(arm_q=desc.ARM_READY)
    robot.run_for(0.3)
    camera = SimStereoCamera(robot)
    try:
        frame = camera.capture()
    finally:
        camera.stop()
    luma = cv2.cvtColor(frame.image, cv2.COLOR_RGB2YUV_I420)[: frame.image.shape[0], : frame.lens.width]
    return np.ascontiguousarray(luma), frame.lens


def test_the_board_is_where_the_probe_looks_for_it(start_picture):
    luma, lens = start_picture
    boxes = readability.patch_boxes(lens)
    assert len(boxes) == len(label_board.STROKES_MM)
    big = [readability.contrast(luma[y0:y1, x0:x1]) for s, (x0, y0, x1, y1) in boxes if s >= 8.0]
    assert min(big) > 0.5, f"the bars stand out where the probe looks ({big})"
    below = max(y1 for _, (_, _, _, y1) in boxes) + 12  # under the board: the floor
    beside = [readability.contrast(luma[below : below + y1 - y0, x0:x1]) for s, (x0, y0, x1, y1) in boxes if s >= 8.0]
    assert max(beside) < min(big) / 2, "and not where it does not"
    same = readability.probe(luma, luma, boxes)
    assert same["smallest_legible_mm"] == same["smallest_rendered_mm"] <= 6.0


def test_blur_makes_the_smallest_legible_stroke_larger_and_noise_breaks_it(start_picture):
    luma, lens = start_picture
    boxes = readability.patch_boxes(lens)
    sizes = []
    for sigma in (0.4, 0.8, 1.3, 3.0):
        got = readability.probe(luma, cv2.GaussianBlur(luma, (0, 0), sigma), boxes)["smallest_legible_mm"]
        sizes.append(np.inf if got is None else got)
    assert sizes == sorted(sizes) and sizes[0] < sizes[2], sizes
    assert sizes[-1] == np.inf, "a picture blurred over several pixels keeps no stroke legible"
    rng = np.random.default_rng(4)
    scrambled = luma.copy()
    for _, (x0, y0, x1, y1) in boxes:  # the bars replaced by noise of the same spread
        region = scrambled[y0:y1, x0:x1]
        scrambled[y0:y1, x0:x1] = rng.permutation(region.ravel()).reshape(region.shape)
    assert readability.probe(luma, scrambled, boxes)["smallest_legible_mm"] is None


def test_a_run_is_summed_up_by_its_median_frame_and_the_letters_it_means():
    probes = [{"smallest_legible_mm": s, "smallest_rendered_mm": 3.0} for s in (4.0, 6.0, 6.0, None, 8.0)]
    out = readability.summary(probes)
    assert out["smallest_legible_stroke_mm"] == 6.0
    assert out["smallest_legible_letter_mm"] == 6.0 * label_board.LETTER_PER_STROKE
    assert readability.summary([])["smallest_legible_stroke_mm"] is None
