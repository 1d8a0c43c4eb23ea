"""Lockstep harnesses: the flight stack and the simulator in simulated time, on the same cores."""
