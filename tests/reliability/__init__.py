"""Reliability tests: bad inputs, numerical faults, determinism, long runs (docs/reliability.md)."""
