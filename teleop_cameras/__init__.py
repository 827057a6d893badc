"""Camera backends beside the simulator's: real stereo fisheye cameras, and a test
pattern for a robot whose cameras are not connected."""
