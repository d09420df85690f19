"""Hatch build hook: a wheel that carries the compiled kernel (`vantage/core/native/libvantage_native.so`, built by
`python -m vantage.core.native.build`) is tagged for this interpreter and platform, not `py3-none-any`: the
library loads only where it was built. Without the library (no compiler at build time) the wheel stays pure
Python, and the numpy reference runs wherever it is installed."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from hatchling.builders.hooks.plugin.interface import BuildHookInterface

#: The library, relative to the project root (the wheel target's `artifacts`).
LIBRARY = Path("backend/vantage/core/native/libvantage_native.so")


class NativeKernelTag(BuildHookInterface):
    def initialize(self, version: str, build_data: dict[str, Any]) -> None:
        if version == "standard" and (Path(self.root) / LIBRARY).is_file():
            build_data["pure_python"] = False
            build_data["infer_tag"] = True
