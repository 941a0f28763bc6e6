"""Command-line tools: reproduction, training, evaluation, benchmarks."""
