"""The real Spot with arm as a robot backend, through the unmodified Spot SDK."""
