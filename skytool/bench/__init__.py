"""Benchmarks behind ``make bench``: time against baselines measured in the same run."""
