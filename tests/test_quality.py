"""The picture-quality figures themselves: a known degradation gives the known PSNR, SSIM
is one for the same picture and falls as the picture loses its structure."""

import math

import cv2
import numpy as np
import pytest

from teleop_benchmarks.quality import eye_circles, psnr, ssim


@pytest.fixture
def picture():
    rng = np.random.default_rng(7)
    base = cv2.resize(rng.integers(0, 256, (60, 120)).astype(np.uint8), (480, 240), interpolation=cv2.INTER_CUBIC)
    return np.clip(base.astype(int) + 0, 20, 235).astype(np.uint8)  # room for the offsets below


def test_a_known_offset_gives_the_known_psnr(picture):
    assert psnr(picture, picture) == math.inf
    shifted = picture + np.uint8(4)  # every pixel 4 levels off: MSE 16
    assert psnr(picture, shifted) == pytest.approx(10 * math.log10(255**2 / 16), abs=1e-9)


def test_known_noise_gives_the_psnr_of_its_variance(picture):
    rng = np.random.default_rng(1)
    noise = rng.choice([-5, 5], size=picture.shape)  # MSE exactly 25
    noisy = (picture.astype(int) + noise).astype(np.uint8)
    assert psnr(picture, noisy) == pytest.approx(10 * math.log10(255**2 / 25), abs=1e-9)


def test_ssim_is_one_for_the_same_picture_and_falls_with_blur_and_noise(picture):
    assert ssim(picture, picture) == pytest.approx(1.0, abs=1e-12)
    soft = [ssim(picture, cv2.GaussianBlur(picture, (0, 0), s)) for s in (0.7, 1.5, 3.0)]
    assert 1.0 > soft[0] > soft[1] > soft[2] > 0.0
    rng = np.random.default_rng(2)
    noisy = np.clip(picture + rng.normal(0, 25, picture.shape), 0, 255).astype(np.uint8)
    assert ssim(picture, noisy) < 0.9
    assert ssim(picture, noisy) == pytest.approx(ssim(noisy, picture), abs=1e-12)  # symmetric


def test_only_the_image_circles_count():
    mask = eye_circles(400, 200)
    assert mask[100, 100] and mask[100, 300] and not mask[0, 0] and not mask[5, 195] and not mask[195, 205]
    sent = np.full((200, 400), 128, np.uint8)
    decoded = sent.copy()
    decoded[~mask] = 0  # the black outside the circles, lost entirely: it does not count
    assert psnr(sent, decoded, mask) == math.inf and ssim(sent, decoded, mask) == pytest.approx(1.0)
    assert psnr(sent, decoded) < 20


def test_pictures_of_different_sizes_are_refused(picture):
    with pytest.raises(ValueError, match="differ in size"):
        psnr(picture, picture[:, :-2])


def test_the_server_gives_back_the_luma_it_sent_only_where_kept_and_only_to_a_credential():
    import httpx
    from helpers import local_config, wait_for

    from teleop_server.serve import ServerThread

    cfg = local_config(eye_size=240)
    cfg.video.keep_frames_every = 3
    with ServerThread(cfg) as srv:
        frames = srv.runtime.frames
        assert wait_for(lambda: frames.latest() is not None and frames.latest().number >= 7, 30)
        number = next(n for n in range(frames.latest().number, 0, -1) if n % 3 == 0)
        auth = {"Authorization": f"Bearer {srv.config.token}"}
        r = httpx.get(f"{srv.url}/api/frames/{number}/luma", headers=auth)
        assert r.status_code == 200
        h, w = int(r.headers["X-Height"]), int(r.headers["X-Width"])
        assert (w, h) == (480, 240)
        sent = np.frombuffer(r.content, np.uint8).reshape(h, w)
        assert np.array_equal(sent, frames.kept_luma(number))
        assert httpx.get(f"{srv.url}/api/frames/{number + 1}/luma", headers=auth).status_code == 404  # not kept
        assert httpx.get(f"{srv.url}/api/frames/{number}/luma").status_code == 401
