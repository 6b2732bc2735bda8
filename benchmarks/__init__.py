"""Benchmarks and the darrms-bench CLI."""
