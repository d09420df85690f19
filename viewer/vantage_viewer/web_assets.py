"""The web viewer's files (index.html, re_viewer.js, re_viewer_bg.wasm) out of the installed rerun-sdk.

Some rerun-sdk wheels ship them as ``rerun/web_viewer.zip``; the Linux wheel of 0.41 instead embeds them
in its extension module (``rerun_bindings.abi3.so``), where the SDK's own web server reads them. No
process, port or network is needed to get them: `ensure_assets` takes them from the zip if there is one,
else out of the extension module, checks each, and writes them once into a cache folder (atomically).

In the module the files lie back to back as ``include_bytes!`` put them: index.html ("Rerun SDK-bundled
web viewer"), favicon, icon, sw.js, re_viewer.js (wasm-bindgen's ``let wasm_bindgen = (function(exports)``),
then the wasm module, whose length follows from its section headers.
"""

from __future__ import annotations

import mmap
import os
import shutil
import tempfile
import threading
import zipfile
from importlib import import_module
from pathlib import Path

ASSETS = ("index.html", "re_viewer.js", "re_viewer_bg.wasm")
MEDIA_TYPES = {".html": "text/html; charset=utf-8", ".js": "text/javascript; charset=utf-8",
               ".wasm": "application/wasm"}
_WASM_MAGIC = b"\x00asm\x01\x00\x00\x00"
_HTML_START = b"<!doctype html>\n<!-- Rerun SDK-bundled web viewer. -->"
_HTML_END = b"<!-- Powered by egui: https://github.com/emilk/egui/ -->\n"
_JS_START = b"let wasm_bindgen = (function(exports) {"
_JS_END = b"})({ __proto__: null });\n"
_lock = threading.Lock()


class AssetsUnavailableError(RuntimeError):
    """The installed rerun-sdk has no web viewer files where this module knows to look."""


def version() -> str:
    """The installed rerun-sdk's version. rerun is imported here, not with this module: the API imports this
    module at start and the SDK costs ≈ 1 CPU-s and tens of MB to import, which only the viewer's files need."""
    return str(import_module("rerun").__version__)


def _leb128(buf: mmap.mmap | bytes, pos: int) -> tuple[int, int]:
    value = shift = 0
    while True:
        byte = buf[pos]
        pos += 1
        value |= (byte & 0x7F) << shift
        shift += 7
        if byte < 0x80:
            return value, pos


def wasm_length(buf: mmap.mmap | bytes, start: int) -> int:
    """Byte length of the WebAssembly module starting at `start`: the header plus every section, walked by
    its (id, LEB128 size) header until the next byte is no section id (ids are 0…13)."""
    if buf[start:start + 8] != _WASM_MAGIC:
        raise AssetsUnavailableError("no WebAssembly module header at the given offset")
    pos, end = start + 8, len(buf)
    while pos < end and buf[pos] <= 13:
        size, body = _leb128(buf, pos + 1)
        if body + size > end:
            break
        pos = body + size
    return pos - start


def _from_extension_module(path: Path) -> dict[str, bytes]:
    with open(path, "rb") as f, mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as m:
        wasm_at = m.find(_WASM_MAGIC)
        if wasm_at < 0 or m.find(_WASM_MAGIC, wasm_at + 1) >= 0:
            raise AssetsUnavailableError(f"{path.name}: expected exactly one embedded WebAssembly module")
        wasm = m[wasm_at:wasm_at + wasm_length(m, wasm_at)]
        js_at = m.rfind(_JS_START, 0, wasm_at)
        js = m[js_at:wasm_at] if js_at >= 0 else b""
        html_at = m.rfind(_HTML_START, 0, max(js_at, 0))
        html_end = m.find(_HTML_END, html_at) if html_at >= 0 else -1
        html = m[html_at:html_end + len(_HTML_END)] if html_end >= 0 else b""
    if not js.endswith(_JS_END) or b"re_viewer.js" not in html or b"re_viewer_bg.wasm" not in html:
        raise AssetsUnavailableError(f"{path.name}: the embedded index.html / re_viewer.js were not where expected")
    return {"index.html": html, "re_viewer.js": js, "re_viewer_bg.wasm": wasm}


def read_assets() -> dict[str, bytes]:
    """The three files as bytes, from rerun's web_viewer.zip if the wheel has one, else its extension module."""
    archive = Path(import_module("rerun").__file__ or "").parent / "web_viewer.zip"
    if archive.is_file():
        with zipfile.ZipFile(archive) as z:
            names = {Path(n).name: n for n in z.namelist()}
            missing = [a for a in ASSETS if a not in names]
            if missing:
                raise AssetsUnavailableError(f"{archive} lacks {', '.join(missing)}")
            return {a: z.read(names[a]) for a in ASSETS}
    module = Path(import_module("rerun_bindings.rerun_bindings").__file__ or "")
    return _from_extension_module(module)


def ensure_assets(cache_root: Path) -> Path:
    """The folder `cache_root/rerun-web-viewer-<version>` holding the viewer's files, made on first use."""
    target = cache_root / f"rerun-web-viewer-{version()}"
    if all((target / a).is_file() for a in ASSETS):
        return target
    with _lock:
        if all((target / a).is_file() for a in ASSETS):
            return target
        cache_root.mkdir(parents=True, exist_ok=True)
        staging = Path(tempfile.mkdtemp(dir=cache_root, prefix=".incoming-"))
        try:
            for name, data in read_assets().items():
                (staging / name).write_bytes(data)
            shutil.rmtree(target, ignore_errors=True)
            os.replace(staging, target)
        except BaseException:
            shutil.rmtree(staging, ignore_errors=True)
            raise
    return target


def media_type(name: str) -> str:
    return MEDIA_TYPES.get(Path(name).suffix, "application/octet-stream")
