"""Two-way audio: the sim lab's sound at the robot, the microphone's stream to the real
page in Chromium (placed, measured), push-to-talk with Chromium's fake microphone back to
the robot's speaker, and what happens when a device is missing or fails."""

import asyncio
import time
import wave

import mujoco
import numpy as np
import pytest
from helpers import local_config, only_session, wait_for

from sim.microphone import WALL_LOSS, SimMicrophone
from sim.robot import SimRobot
from teleop_clients.browser_operator import BrowserOperator, available
from teleop_hardware.audio import CHUNK, SAMPLE_RATE, Microphone, dominant_frequency, level_db
from teleop_server.assembly import make_audio
from teleop_server.serve import ServerThread
from teleop_webrtc.audio import MicrophoneTap

if available():
    raise RuntimeError(f"the audio browser tests need Chromium and the page's npm packages: {available()}")

VOICE_HZ = 660.0  # the sim person's (sim/microphone.py)
OPERATOR_HZ = 880.0  # the tone the fake microphone plays


def set_pose(robot, x, y, yaw=0.0):
    with robot.lock:
        m = robot.model
        for j, v in zip(("base_x", "base_y", "base_yaw"), (x, y, yaw)):
            robot.data.qpos[m.jnt_qposadr[m.joint(j).id]] = v


def test_the_sim_microphone_hears_the_person_louder_nearer_and_less_through_a_wall():
    robot = SimRobot.from_config(SimRobot.Config(base_pose=(15.0, 9.0, 0.0)))
    mic = SimMicrophone(robot)
    levels = {}
    for name, pose in {"3 m": (15.0, 9.0), "2 m": (16.0, 9.0), "through the wall": (13.0, 9.0)}.items():
        set_pose(robot, *pose)
        mic.update()
        sound = np.concatenate([mic.chunk() for _ in range(50)])  # 1 s
        levels[name] = level_db(sound)
        if name != "through the wall":
            assert abs(dominant_frequency(sound) - VOICE_HZ) < 0.02 * VOICE_HZ
            d = mic.direction()
            assert d[0] > 0.8 and abs(d[1]) < 0.05, d  # ahead: the person stands in front
    assert levels["2 m"] > levels["3 m"] + 2.0, levels  # 1/r: about 3.5 dB nearer
    # The wall: behind it a quarter of the amplitude the distance alone would give.
    set_pose(robot, 13.0, 9.0)
    mic.update()
    m = robot.model
    with robot.lock:
        mujoco.mj_kinematics(m, robot.data)
        at = (robot.data.site("eye_left").xpos + robot.data.site("eye_right").xpos) / 2
        person = robot.data.body("person_1").xpos.copy()
    person[2] = 1.6
    free = 1.0 / float(np.linalg.norm(person - at))
    assert mic.gain_of("person_1 voice") == pytest.approx(WALL_LOSS * free, rel=0.05)


class Broken(Microphone):
    def chunk(self, samples=CHUNK):
        raise OSError("device unplugged")


def test_a_missing_or_failing_microphone_is_reported_and_the_stream_goes_on_with_silence():
    async def run(mic):
        tap = MicrophoneTap(mic)
        q = tap.subscribe()
        tap.start()
        got = [await asyncio.wait_for(q.get(), 2.0) for _ in range(5)]
        tap.stop()
        return tap, got

    for mic, fault in ((None, "no microphone"), (Broken(), "device unplugged")):
        tap, got = asyncio.run(run(mic))
        assert all(c.size == CHUNK and not c.any() for c in got)  # silence, on time
        assert fault in tap.fault
    assert make_audio("microphone", "sim", {}, robot=object()) is None  # no sim lab: none, not a crash


def tone_wav(path, hz: float, seconds: float = 10.0) -> None:
    t = np.arange(int(seconds * SAMPLE_RATE)) / SAMPLE_RATE
    with wave.open(str(path), "wb") as w:
        w.setnchannels(1)
        w.setsampwidth(2)
        w.setframerate(SAMPLE_RATE)
        w.writeframes((0.4 * np.sin(2 * np.pi * hz * t) * 32767).astype(np.int16).tobytes())


def median_page_level(b, readings: int = 15, limit: float = 15.0) -> float:
    """The median level the page hears while sound arrives: a starved machine's page may go
    without audio for a while (its level then reads the floor, -120 dB), and those gaps say
    nothing of how loud the person is. No sound at all within `limit` s fails."""
    values, deadline = [], time.monotonic() + limit
    while len(values) < readings and time.monotonic() < deadline:
        level = b.eval(expr="teleop.audio.level")["value"]
        if level > -90:
            values.append(level)
        b.sleep(ms=100)
    assert len(values) == readings, f"the page heard sound in {len(values)} of its readings in {limit:.0f} s"
    return float(np.median(values))


PAGE_AUDIO_SENT = """teleop.link.pc.getStats().then((stats) => {
  let n = 0;
  stats.forEach((r) => { if (r.type === 'outbound-rtp' && r.kind === 'audio') n += r.packetsSent; });
  return n;
})"""


def page_sent(b) -> int:
    """The audio packets the page itself has sent (its peer connection's own count)."""
    return int(b.eval(expr=PAGE_AUDIO_SENT)["value"])


def page_sending(b, seconds: float) -> int:
    """The audio packets the page sends in `seconds`."""
    start = page_sent(b)
    b.sleep(ms=int(seconds * 1000))
    return page_sent(b) - start


def test_the_page_hears_the_person_louder_as_the_robot_nears_and_push_to_talk_reaches_the_robot(tmp_path):
    wav = tmp_path / "operator.wav"
    tone_wav(wav, OPERATOR_HZ)
    cfg = local_config(eye_size=240, audio=True, robot_options={"base_pose": (14.6, 9.0, 0.0)})
    with ServerThread(cfg) as srv, BrowserOperator(log_path=tmp_path / "browser.log") as b:
        rt = srv.runtime
        b.open(url=f"{srv.url}/?token={cfg.token}&name=officer", microphone=str(wav))
        b.wait_video(frames=5)
        session = only_session(rt)
        assert "m=audio" in session.pc.localDescription.sdp
        # The robot's microphone reaches the page: the person's voice, from ahead.
        b.wait_for(expr="teleop.audio.playing && teleop.audio.frequency !== null", ms=20000)
        assert wait_for(
            lambda: abs((b.eval(expr="teleop.audio.frequency")["value"] or 0) - VOICE_HZ) < 0.02 * VOICE_HZ, 10
        ), b.eval(expr="teleop.audio.frequency")
        direction = b.eval(expr="teleop.telemetry.audio.direction")["value"]
        assert direction[0] > 0.8, direction
        far = median_page_level(b)
        # Nothing goes to the robot while push-to-talk is up.
        b.sleep(ms=1000)
        assert session.voice.frames == 0 and rt.speaker.samples_played == 0
        # Drive toward the person (W on the desktop page), then listen again.
        x0 = rt.robot.state().base_pose[0]
        b.key(key="w", action="down")
        wait_for(lambda: rt.robot.state().base_pose[0] > x0 + 1.2, 15)
        b.key(key="w", action="up")
        assert rt.robot.state().base_pose[0] > x0 + 1.0, rt.robot.state().base_pose
        near = median_page_level(b)
        assert near > far + 2.0, (far, near)
        # Hold V: the fake microphone's tone reaches the robot's speaker and the HUD says so.
        b.key(key="v", action="down")
        assert wait_for(lambda: rt.speaker.samples_played > SAMPLE_RATE, 15), session.voice.frames
        assert abs(rt.speaker.frequency() - OPERATOR_HZ) < 0.02 * OPERATOR_HZ, rt.speaker.frequency()
        assert wait_for(lambda: rt.audio_status(session)["operator_heard"], 5)
        b.wait_for(expr="document.getElementById('hud-audio').textContent.includes('heard')", ms=5000)
        # Released: the page stops sending (its own count of the packets it sent stops; a
        # busy machine's page may act on the key late), and the robot gets no more than it sent.
        b.key(key="v", action="up")
        b.wait_for(expr="document.getElementById('hud-audio').textContent.includes('hold V')", ms=5000)
        assert wait_for(lambda: page_sending(b, 0.5) == 0, 8)
        sent = page_sent(b)
        assert page_sending(b, 1.5) == 0, "the page sends nothing while push-to-talk is up"
        assert wait_for(lambda: not rt.audio_status(session)["operator_heard"], 5)
        assert session.voice.frames <= sent, (session.voice.frames, sent)

        # Talking, the page loses focus with V still held: the microphone closes, and the
        # key held from before opens nothing again; only a fresh press does.
        def sending(seconds: float) -> int:
            start = session.voice.frames
            b.sleep(ms=int(seconds * 1000))
            return session.voice.frames - start

        b.key(key="v", action="down")
        assert wait_for(lambda: rt.audio_status(session)["operator_heard"], 10)
        b.eval(expr="window.dispatchEvent(new Event('blur'))")
        b.wait_for(expr="document.getElementById('hud-notice').textContent.includes('microphone closed')", ms=5000)
        assert wait_for(lambda: page_sending(b, 0.5) == 0, 8)
        assert page_sending(b, 1.5) == 0  # the key is still down: nothing
        b.key(key="v", action="up")
        b.key(key="v", action="down")
        assert wait_for(lambda: sending(0.5) > 5, 10)
        b.key(key="v", action="up")


def test_only_the_page_that_holds_control_is_played_on_the_robot():
    import av

    from sim.speaker import SimSpeaker
    from teleop_webrtc.audio import VoiceReceiver

    def frame(i):  # 20 ms of a continuous tone
        t = (i * 960 + np.arange(960)) / SAMPLE_RATE
        pcm = (0.4 * np.sin(2 * np.pi * OPERATOR_HZ * t) * 32767).astype(np.int16)
        f = av.AudioFrame.from_ndarray(pcm.reshape(1, -1), format="s16", layout="mono")
        f.sample_rate, f.pts = SAMPLE_RATE, i * 960
        return f

    holds = {"value": False}
    speaker = SimSpeaker()
    voice = VoiceReceiver(speaker, lambda: holds["value"])
    for i in range(20):
        voice._take(frame(i))
    assert speaker.samples_played == 0 and voice.refused > 0 and not voice.heard  # a watcher is not heard
    holds["value"] = True
    for i in range(20, 70):
        voice._take(frame(i))
    assert speaker.samples_played > 0.5 * SAMPLE_RATE and voice.heard
    assert abs(speaker.frequency(0.5) - OPERATOR_HZ) < 0.02 * OPERATOR_HZ
