"""Benchmarks and device-side studies; see bench/README.md."""
