"""Benchmarks behind `python -m simplex_deform bench` (outside core: they time and print)."""
