"""Benchmarks: each ``bench_<x>.py`` times one part of the system and reports through `report`.

Speed is measured here, never asserted in tests. Each benchmark measures its baseline in the
same run and reports ratios, which hold on shared, noisy machines where absolute times do not.
"""
