"""The serial foot pedal: protocol, reader, calibration, velocity mapping, emulator."""
