"""Benchmark drivers: learn, evaluate and tabulate across environments and methods."""
