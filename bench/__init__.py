"""Vantage benchmarks: every figure is a ratio against a baseline measured in the same run.

    uv run python -m bench.run            # full run, writes bench/results.json (make bench)
    uv run python -m bench.run --quick    # tiny inputs, seconds; writes to a temp dir (the test suite)
"""
