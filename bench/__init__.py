"""Benchmarks: each ``bench_<x>.py`` times one part of the system and reports through `report`.

Speed is measured here, never asserted in tests. Each benchmark measures its baseline in the
same run and reports ratios, which hold on shared, noisy machines where absolute times do not.
"""

from mocap_retrieval.plugins._import_name import check_import_name

check_import_name(__name__, "bench")
