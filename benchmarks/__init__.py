"""Benchmark scripts, one per figure of docs/benchmarks.md (run them all with run_all.py)."""
