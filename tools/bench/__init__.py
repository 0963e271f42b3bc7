"""Benchmarks and stress tests, run by hand: they report figures (speed, lateness, latency, fuzz and soak),
never assert timing."""
