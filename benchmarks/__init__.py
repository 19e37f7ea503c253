"""Benchmarks: `python -m benchmarks.<name>` prints `name: value unit` lines."""
