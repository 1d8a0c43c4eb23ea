"""The built-in PX4-like simulator, planning environment, harnesses and benchmarks."""
