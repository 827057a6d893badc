"""A recorded stereo clip of the sim for `teleop bench latency --camera file:CLIP`: the
stack's own latency measured with the file camera playing it at its rate, without the
renderer taking a core from the server and the client.

The clip is rendered offline (the arm sweeping through the view, so the encoder sees a
moving picture as it does live) and written nearly losslessly, so the picture the file
camera hands on is the rendered one.
"""

from __future__ import annotations

import fractions
from pathlib import Path

import numpy as np


def make_clip(path: Path, seconds: float = 6.0, fps: float = 30.0, eye_size: int = 960, progress=None) -> Path:
    """Render the sim's stereo pair for `seconds` at `fps` into a side-by-side MP4."""
    import av

    from sim.camera import SimStereoCamera
    from sim.robot import SimRobot
    from teleop_hardware import description as desc

    robot = SimRobot(arm_q=desc.ARM_READY)
    camera = SimStereoCamera(robot, eye_size=eye_size, fps=fps)
    path.parent.mkdir(parents=True, exist_ok=True)
    rate = int(round(fps))
    frames = int(round(seconds * fps))
    steps = max(1, int(round(1.0 / fps / robot.model.opt.timestep)))
    ready = np.array(desc.ARM_READY, dtype=float)
    with av.open(str(path), "w") as out:
        stream = out.add_stream("libx264", rate=fractions.Fraction(rate, 1))
        stream.width, stream.height, stream.pix_fmt = 2 * eye_size, eye_size, "yuv420p"
        stream.options = {"crf": "8", "preset": "veryfast"}
        try:
            for i in range(frames):
                phase = 2 * np.pi * i / frames
                robot.command_arm(ready + np.array([0.5 * np.sin(phase), 0.15 * np.sin(2 * phase), 0, 0, 0, 0]))
                robot.step(steps)
                rgb = camera.capture().image
                frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(rgb), format="rgb24")
                out.mux(stream.encode(frame))
                if progress is not None:
                    progress(i + 1, frames)
            out.mux(stream.encode(None))
        finally:
            camera.stop()
    return path
