"""The maker of Rerun live streams that the interfaces hand to imports (`vantage.services.importer.Imports`).

Its own module, without rerun at the top: a server or CLI that is not streaming never imports the SDK.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any


def live_factory(rerun_url: str | None, timeout_s: float = 2.0) -> Callable[[int], Any] | None:
    """`session_id → LiveStream` to the Rerun viewer at `rerun_url` (VANTAGE_RERUN_URL), or None when unset;
    its handshake and each flush wait at most `timeout_s` seconds (VANTAGE_RERUN_TIMEOUT_S)."""
    if not rerun_url:
        return None
    from vantage_viewer.live import LiveStream

    return lambda session_id: LiveStream(rerun_url, session_id=session_id, timeout_s=timeout_s)
