"""The flight runners: batch (compiled, one process), lockstep (the real programs on one simulated clock),
live (the real programs in real time) and against ArduPilot's SITL binary, with their scoring."""
