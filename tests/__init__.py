"""Vantage's test suite (see the README, Development)."""

import os

# The Rerun SDK logs from Rust straight to the terminal, also after a test has ended: a stream that cannot reach
# a viewer retries in a background thread and reports each failed flush as an ERROR line. The tests of that case
# check what Vantage does about it (a warning, no exception), so those two loggers stay quiet in the suite; a
# RUST_LOG set by the caller wins.
os.environ.setdefault("RUST_LOG", "warn,re_sdk::recording_stream=off,re_grpc_client=off")
