"""Measured performance of usv-cosim; `make bench` writes benchmarks/RESULTS.md."""
