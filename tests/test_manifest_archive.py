"""session.json validation, the folder scan and safe zip extraction: every bad case names its problem."""

from __future__ import annotations

import io
import json
import stat
import zipfile
from pathlib import Path, PurePosixPath

import pytest

from vantage.errors import InvalidInputError
from vantage.services.archive import ZipLimits, extract_session_zip
from vantage.services.import_plan import scan_folder
from vantage.services.manifest import parse_manifest

GOOD = {
    "name": "rail test", "board": {"cols": 11, "rows": 8, "square_mm": 15},
    "camera": {"name": "cam"}, "locations": [{"label": "LOC1", "d_mm": 0}, {"label": "LOC2", "d_mm": 530}],
}


def manifest(**changes: object) -> bytes:
    data = json.loads(json.dumps(GOOD))
    data.update(changes)
    return json.dumps(data).encode()


def test_good_manifest_picks_the_first_location_as_reference() -> None:
    m = parse_manifest(manifest())
    assert m.reference.label == "LOC1" and m.board.pairing == "x_edges"


@pytest.mark.parametrize(("payload", "needle"), [
    (b"{not json", "invalid JSON at line 1"),
    (b"[1, 2]", "expected a JSON object"),
    (b"\xff\xfe", "not UTF-8"),
    (manifest(colour="red"), "colour: unknown field"),
    (manifest(board={"cols": 11, "rows": 8}), "board.square_mm: missing required field"),
    (manifest(locations=[{"label": "LOC1", "d_mm": -5}]), "locations.0.d_mm"),
    (manifest(locations=[{"label": "LOC1"}]), "locations.0.d_mm: missing required field"),
    (manifest(locations=[{"label": "A", "d_mm": 0}, {"label": "A", "d_mm": 1}]), "duplicate location labels: A"),
    (manifest(locations=[{"label": "A", "d_mm": 0, "reference": True}, {"label": "B", "d_mm": 1, "reference": True}]),
     "only one location may be the reference"),
    (manifest(locations=[{"label": "../etc", "d_mm": 0}]), "locations.0.label"),
    (manifest(board={"cols": 1, "rows": 8, "square_mm": 15}), "board.cols"),
    (manifest(locations=[]), "locations"),
])
def test_bad_manifests_name_the_field(payload: bytes, needle: str) -> None:
    with pytest.raises(InvalidInputError, match="session.json") as info:
        parse_manifest(payload)
    assert needle in str(info.value)


def _folder(tmp_path: Path, files: dict[str, bytes], m: bytes | None = None) -> Path:
    root = tmp_path / "s"
    root.mkdir()
    (root / "session.json").write_bytes(m or manifest())
    for name, data in files.items():
        p = root / name
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_bytes(data)
    return root


PNG = b"\x89PNG\r\n\x1a\nrest"


def test_scan_indexes_images_bursts_and_tracker(tmp_path: Path) -> None:
    root = _folder(tmp_path, {"LOC1/01.png": PNG, "LOC1/02.png": PNG, "LOC1/bursts/01/000.png": PNG,
                              "LOC1/bursts/01/001.png": PNG, "LOC2/01.jpg": PNG, "tracker.csv": b"stop,x_mm\n"})
    f = scan_folder(root)
    assert sorted(f.locations["LOC1"].images) == ["01", "02"]
    assert [p.name for p in f.locations["LOC1"].bursts["01"]] == ["000.png", "001.png"]
    assert f.tracker_csv == Path("tracker.csv")


@pytest.mark.parametrize(("files", "needle"), [
    ({"LOC1/01.png": PNG}, "location LOC2: folder LOC2/ is missing"),
    ({"LOC1/01.png": PNG, "LOC2/01.png": PNG, "LOC3/01.png": PNG}, "folder LOC3/ is not a location"),
    ({"LOC1/01.png": PNG, "LOC1/01.jpg": PNG, "LOC2/01.png": PNG}, "two images for stop '01'"),
    ({"LOC1/01.png": PNG, "LOC1/notes.txt": b"x", "LOC2/01.png": PNG}, "LOC1/notes.txt: unsupported file"),
    ({"LOC1/01.png": PNG, "LOC2/.keep": b""}, "location LOC2: no images and no calibration"),
    ({"LOC1/01.png": PNG, "LOC1/calibration.yml": b"x", "LOC2/01.png": PNG}, "both images and calibration.yml"),
    ({"LOC1/01.png": PNG, "LOC1/bursts/01/a.txt": b"x", "LOC2/01.png": PNG}, "not image files: a.txt"),
])
def test_scan_errors_name_the_file(tmp_path: Path, files: dict[str, bytes], needle: str) -> None:
    with pytest.raises(InvalidInputError) as info:
        scan_folder(_folder(tmp_path, files))
    assert needle in str(info.value)


def test_scan_without_manifest(tmp_path: Path) -> None:
    with pytest.raises(InvalidInputError, match="no session.json"):
        scan_folder(tmp_path)


def _zip(entries: list[tuple[str | zipfile.ZipInfo, bytes]]) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as z:
        for name, data in entries:
            z.writestr(name, data)
    return buf.getvalue()


def _extract(tmp_path: Path, data: bytes, limits: ZipLimits | None = None, threads: int = 1) -> Path:
    src = tmp_path / "in.zip"
    src.write_bytes(data)
    return extract_session_zip(src, tmp_path / "out", limits, threads=threads)


def test_threaded_extraction_writes_the_same_tree(tmp_path: Path) -> None:
    import random

    rng = random.Random(5)
    entries = [("session.json", b"{}")] + [
        (f"LOC{k % 3 + 1}/{k:02d}.png", PNG + rng.randbytes(rng.randrange(1, 300_000))) for k in range(23)]
    data = _zip(entries)
    trees = []
    for threads in (1, 3):
        base = tmp_path / f"t{threads}"
        base.mkdir()
        out = _extract(base, data, threads=threads)
        trees.append({p.relative_to(out).as_posix(): p.read_bytes() for p in sorted(out.rglob("*")) if p.is_file()})
    assert trees[0] == trees[1] == {name: body for name, body in entries}


def test_extracts_a_wrapped_folder(tmp_path: Path) -> None:
    out = _extract(tmp_path, _zip([("demo/session.json", b"{}"), ("demo/LOC1/01.png", PNG)]))
    assert (out / "session.json").exists() and (out / "LOC1" / "01.png").read_bytes() == PNG


def _symlink_entry() -> zipfile.ZipInfo:
    info = zipfile.ZipInfo("LOC1/link.png")
    info.external_attr = (stat.S_IFLNK | 0o777) << 16
    return info


@pytest.mark.parametrize(("entries", "needle"), [
    ([("session.json", b"{}"), ("../evil.txt", b"x")], "contains '..'"),
    ([("session.json", b"{}"), ("/etc/evil", b"x")], "absolute path"),
    ([("session.json", b"{}"), (_symlink_entry(), b"/etc/passwd")], "symbolic links"),
    ([("session.json", b"{}"), ("LOC1/big.png", b"\0" * (8 << 20))], "compression ratio"),
])
def test_hostile_zips_are_refused_and_nothing_remains(tmp_path: Path, entries: list, needle: str) -> None:
    with pytest.raises(InvalidInputError, match=needle.replace("(", r"\(")):
        _extract(tmp_path, _zip(entries))
    assert not (tmp_path / "out").exists()
    assert not (tmp_path / "evil.txt").exists()


@pytest.mark.parametrize("threads", [1, 3])
def test_total_size_limit(tmp_path: Path, threads: int) -> None:
    # Each entry is within the limit; together they are not, whichever thread writes which.
    data = _zip([("session.json", b"{}")] + [(f"LOC1/{k}.png", bytes(range(256)) * 160) for k in range(6)])
    with pytest.raises(InvalidInputError, match="unpacks to"):
        _extract(tmp_path, data, ZipLimits(max_total_bytes=100_000), threads=threads)
    assert not (tmp_path / "out").exists()


def test_truncated_and_empty_zips(tmp_path: Path) -> None:
    good = _zip([("session.json", b"{}"), ("LOC1/01.png", PNG * 1000)])
    with pytest.raises(InvalidInputError, match="not a readable zip"):
        _extract(tmp_path, good[: len(good) // 2])
    with pytest.raises(InvalidInputError, match="the zip is empty"):
        _extract(tmp_path, _zip([]))
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("threads", [1, 3])
def test_corrupt_entry(tmp_path: Path, threads: int) -> None:
    import random

    rng = random.Random(1)
    text = "".join(rng.choice("abcdefgh ") for _ in range(20_000)).encode()
    good = [(f"LOC2/{k:02d}.png", PNG * 50) for k in range(5)]
    data = bytearray(_zip([("session.json", b"{}"), ("LOC1/01.png", text), *good]))
    start = data.find(b"LOC1/01.png") + len("LOC1/01.png")
    data[start + 200:start + 260] = b"\xff" * 60  # damage the deflate stream, keep the directory intact
    with pytest.raises(InvalidInputError, match="'LOC1/01.png' is corrupt"):
        _extract(tmp_path, bytes(data), threads=threads)
    assert not (tmp_path / "out").exists()


def test_streaming_extraction_raises_an_entry_error_to_every_waiter(tmp_path: Path) -> None:
    import random

    from vantage.services.archive import ZipExtraction

    rng = random.Random(2)
    text = "".join(rng.choice("abcdefgh ") for _ in range(20_000)).encode()
    good = {f"LOC2/{k:02d}.png": PNG * 40 for k in range(6)}
    data = bytearray(_zip([("session.json", b"{}"), *good.items(), ("LOC1/01.png", text)]))
    start = data.find(b"LOC1/01.png") + len("LOC1/01.png")
    data[start + 200:start + 260] = b"\xff" * 60
    src = tmp_path / "in.zip"
    src.write_bytes(bytes(data))
    # The damaged entry is asked for first, so the one thread fails before writing any other file.
    extraction = ZipExtraction(src, tmp_path / "out", threads=1, first=[PurePosixPath("LOC1/01.png")])
    for name in good:
        with pytest.raises(InvalidInputError, match="'LOC1/01.png' is corrupt"):
            extraction.ready(tmp_path / "out" / name)
    with pytest.raises(InvalidInputError, match="corrupt"):
        extraction.wait_all()
    extraction.close()


def test_a_stopped_extraction_serves_what_it_wrote_and_refuses_the_rest(tmp_path: Path) -> None:
    from vantage.services.archive import ExtractionStopped, ZipExtraction

    entries = {"session.json": b"{}", **{f"LOC1/{k:03d}.png": PNG + bytes([k % 256]) * 5000 for k in range(150)}}
    src = tmp_path / "in.zip"
    src.write_bytes(_zip(list(entries.items())))
    extraction = ZipExtraction(src, tmp_path / "out", threads=2)
    extraction.close()  # at once: some entries are written, the rest never will be
    written = stopped = 0
    for name, body in entries.items():
        try:
            assert extraction.ready(tmp_path / "out" / name).read_bytes() == body
            written += 1
        except ExtractionStopped:
            stopped += 1
    assert written + stopped == len(entries)
