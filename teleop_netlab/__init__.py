"""The test network: a real TURN server and an impaired link in front of it, on loopback."""
