"""The teleop server: serves the headset page, streams stereo video, runs the control loop."""
