"""Shared plumbing below every part: the fixed-rate real-time loop and percentile figures."""
