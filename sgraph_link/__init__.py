"""The Behavior-Oriented Situational Graph, the levels of autonomy and the handover of control."""
