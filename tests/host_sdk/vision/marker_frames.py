"""Kept for benchmarks/bench_tracking.py, which still imports it by path: the helper lives in hw_mocks.spots."""

from hw_mocks.spots import spread_points

__all__ = ["spread_points"]
