"""A job's total work, estimated before it starts from its inputs, and the bound it must stay under.

An import, an extension and a re-solve are refused at submission (422 `JobTooLargeError`, nothing created)
when their estimate passes `VANTAGE_JOB_MAX_WORK_S` or `VANTAGE_JOB_MAX_MEGAPIXELS` (docs/limits.md
"Jobs"). The estimate is in seconds *on the reference machine* (the fixed cost model `WORK_MODEL`), so the
same upload gets the same answer on every machine and every run; no live timing is involved.

What is counted, per job:

* decode: every image and burst frame decoded once, pixels × `filters.REFERENCE_NS_PER_OP["decode"]`;
* detection: one board detection per image, pixels × `DETECT_NS_PER_PX`;
* the filter study, per burst stop of F frames of P pixels: the mean of the whole burst and its detection,
  then for each candidate with N ≤ F frames, min(4, F // N) groups, each filtered (the cost model
  `filters.cost_reference_ms`, `filters.COST_MODEL`, scaled to P) and detected;
* calibration: views × inner corners × (1 + `VANTAGE_RESAMPLE`) solves, × `CALIBRATE_NS_PER_CORNER`.

Pixels come from each image's header (PNG, JPEG, BMP; TIFF through Pillow), read from the upload without
decoding it; an image whose header cannot be read counts as `VANTAGE_MAX_IMAGE_MEGAPIXELS`, the most the job
would decode.
"""

from __future__ import annotations

import io
import struct
import warnings
import zipfile
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath

from vantage.core import filters as filt
from vantage.errors import InvalidInputError
from vantage.services.import_plan import ImportPlan, SourceIndex
from vantage.settings import Settings

#: The version of the work model (the constants below and the formula of the module docstring).
WORK_MODEL = "job-work/1"
#: ns per pixel of one board detection that finds the board (`core.detection.detect_corners`, 9 × 6 board on
#: the 640 × 480 views of the OpenCV sample set: 60–175 ns/px on a shared 2-core VM at load ≈ 20). A view
#: whose board is not found costs up to 20 × more; that is not known before the job runs.
DETECT_NS_PER_PX = 100.0
#: ns per inner corner of one view of one calibration solve (`cv2.calibrateCamera`, 26 views × 54 corners:
#: 57 ms, load ≈ 20).
CALIBRATE_NS_PER_CORNER = 40_000.0
#: Groups per candidate and stop the filter study uses (`core.filters.filter_study` `max_groups`).
STUDY_GROUPS = 4
#: Bytes of an image file read for its header: first `FIRST_READ_BYTES`, then up to `HEADER_BYTES`.
FIRST_READ_BYTES = 1 << 12
HEADER_BYTES = 1 << 18


class JobTooLargeError(InvalidInputError):
    """A job's estimated work passes a limit (the message names the limit, its value and the figure found)."""


@dataclass(frozen=True)
class WorkLimits:
    """The bounds of one job: reference seconds, decoded megapixels; the per-image cap (MP) for unread headers."""

    max_work_s: float
    max_megapixels: float
    max_image_megapixels: float

    @classmethod
    def of(cls, settings: Settings) -> WorkLimits:
        return cls(settings.job_max_work_s, settings.job_max_megapixels, settings.max_image_megapixels)


@dataclass
class WorkEstimate:
    """A job's estimated work: seconds on the reference machine by part, and the megapixels it decodes."""

    parts_s: dict[str, float] = field(default_factory=dict)
    megapixels: float = 0.0
    #: Why each part is what it is, e.g. "20 candidates × 8 burst stops" (part → text).
    why: dict[str, str] = field(default_factory=dict)

    @property
    def total_s(self) -> float:
        return sum(self.parts_s.values())

    def add(self, part: str, seconds: float) -> None:
        self.parts_s[part] = self.parts_s.get(part, 0.0) + seconds

    def describe(self) -> str:
        parts = sorted(self.parts_s.items(), key=lambda kv: -kv[1])
        return ", ".join(f"{name} {s:.0f} s" + (f" ({self.why[name]})" if name in self.why else "")
                         for name, s in parts if s >= 0.5) or "nothing"

    def check(self, limits: WorkLimits, what: str) -> None:
        """Raise JobTooLargeError when this estimate passes a limit of `limits`; `what` names the job."""
        if self.megapixels > limits.max_megapixels:
            raise JobTooLargeError(
                f"{what} would decode {self.megapixels:.0f} megapixels (images and burst frames), above "
                f"VANTAGE_JOB_MAX_MEGAPIXELS = {limits.max_megapixels:g}; send fewer or smaller images")
        if self.total_s > limits.max_work_s:
            raise JobTooLargeError(
                f"{what}: estimated work {self.total_s:.0f} s on the reference machine ({self.describe()}; cost "
                f"model {WORK_MODEL}), above VANTAGE_JOB_MAX_WORK_S = {limits.max_work_s:g}; use fewer or cheaper "
                "filter candidates (analysis.filters), fewer bursts or smaller images")


# --- pixels from image headers -----------------------------------------------------------------------------------


def _png_size(head: bytes) -> tuple[int, int] | None:
    if head[:8] == b"\x89PNG\r\n\x1a\n" and head[12:16] == b"IHDR" and len(head) >= 24:
        w, h = struct.unpack(">II", head[16:24])
        return w, h
    return None


_SOF = {0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF}


def _jpeg_size(head: bytes) -> tuple[int, int] | None:
    if head[:2] != b"\xff\xd8":
        return None
    i = 2
    while i + 9 <= len(head):
        if head[i] != 0xFF:
            return None
        marker = head[i + 1]
        if marker == 0xFF:  # fill byte
            i += 1
            continue
        if marker in (0x01, *range(0xD0, 0xD8)):  # markers without a length
            i += 2
            continue
        (length,) = struct.unpack(">H", head[i + 2:i + 4])
        if marker in _SOF:
            h, w = struct.unpack(">HH", head[i + 5:i + 9])
            return w, h
        i += 2 + length
    return None


def _bmp_size(head: bytes) -> tuple[int, int] | None:
    if head[:2] == b"BM" and len(head) >= 26:
        w, h = struct.unpack("<ii", head[18:26])
        return abs(w), abs(h)
    return None


def _pillow_size(head: bytes) -> tuple[int, int] | None:
    from PIL import Image

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # Pillow's decompression-bomb warning: the size is what we want
            with Image.open(io.BytesIO(head)) as im:
                return im.size
    except Exception:  # Pillow raises many kinds on a truncated or foreign header: unreadable, counted as the cap
        return None


def header_pixels(head: bytes) -> int | None:
    """Pixels (width × height) an image file starting with `head` declares, or None when it cannot be read."""
    for reader in (_png_size, _jpeg_size, _bmp_size, _pillow_size):
        size = reader(head)
        if size is not None:
            return size[0] * size[1]
    return None


class PixelReader:
    """The pixels of the images of an upload (`SourceIndex`), from their headers; one zip handle for all."""

    def __init__(self, index: SourceIndex, cap_px: int) -> None:
        self.index, self.cap_px = index, cap_px
        self._zip = zipfile.ZipFile(index.path) if index.kind == "zip" else None

    def __enter__(self) -> PixelReader:
        return self

    def __exit__(self, *exc: object) -> None:
        if self._zip is not None:
            self._zip.close()

    def pixels(self, rel: Path) -> int:
        """Pixels of image `rel` (relative to the session folder); the cap when its header cannot be read."""
        name = self.index.entries.get(PurePosixPath(rel.as_posix()))
        if name is None:
            return self.cap_px
        try:
            with self._zip.open(name) if self._zip is not None else open(self.index.path / name, "rb") as f:
                head = f.read(FIRST_READ_BYTES)  # a PNG's or a plain JPEG's header; EXIF or TIFF may need more
                px = header_pixels(head)
                if px is None and len(head) == FIRST_READ_BYTES:
                    px = header_pixels(head + f.read(HEADER_BYTES - FIRST_READ_BYTES))
        except (OSError, zipfile.BadZipFile, RuntimeError, NotImplementedError):
            return self.cap_px
        return self.cap_px if px is None else px


# --- the estimate --------------------------------------------------------------------------------------------------


def _study_s(frames: int, px: int, candidates: Sequence[filt.FilterSpec]) -> float:
    """Reference seconds of the filter study of one burst stop: `frames` frames of `px` pixels each."""
    scale = px / filt.COST_FRAME_PX
    detect_s = px * DETECT_NS_PER_PX * 1e-9
    total = filt.cost_reference_ms(filt.FilterSpec("mean", frames)) * scale * 1e-3 + detect_s  # the whole burst
    for c in candidates:
        groups = min(STUDY_GROUPS, frames // c.n_frames)
        total += groups * (filt.cost_reference_ms(c) * scale * 1e-3 + detect_s)
    return total


def add_images(est: WorkEstimate, pixels: Iterable[int]) -> None:
    """Decode and detect each image (`pixels`: one count per image)."""
    px = list(pixels)
    total = sum(px)
    est.megapixels += total / 1e6
    est.add("decode", total * filt.REFERENCE_NS_PER_OP["decode"] * 1e-9)
    est.add("detection", total * DETECT_NS_PER_PX * 1e-9)
    if px:
        est.why["detection"] = f"{len(px)} images, {total / 1e6:.0f} MP"


def add_bursts(est: WorkEstimate, bursts: Mapping[str, Sequence[int]], candidates: Sequence[filt.FilterSpec]) -> None:
    """Decode the frames of each burst stop (stop → pixels of each frame) and study `candidates` on them."""
    n = 0
    for frames in bursts.values():
        if not frames:
            continue
        n += 1
        total = sum(frames)
        est.megapixels += total / 1e6
        est.add("decode", total * filt.REFERENCE_NS_PER_OP["decode"] * 1e-9)
        est.add("filter study", _study_s(len(frames), max(frames), candidates))
    if n:
        est.why["filter study"] = f"{len(candidates)} candidate(s) × {n} burst stop(s)"


def add_calibration(est: WorkEstimate, views: int, corners: int, resample: int) -> None:
    """`views` views of `corners` inner corners each, solved once and `resample` times more (jackknife)."""
    est.add("calibration", views * corners * (1 + resample) * CALIBRATE_NS_PER_CORNER * 1e-9)
    if views:
        est.why["calibration"] = f"{views} views × {corners} corners × {1 + resample} solves"


def estimate_plan(plan: ImportPlan, index: SourceIndex, corners: int, candidates: Sequence[filt.FilterSpec],
                  resample: int, cap_px: int) -> WorkEstimate:
    """The work of an import or extension `plan` read from `index`: its images, intrinsics images and burst
    frames (pixels from their headers, `cap_px` for an unreadable one), boards of `corners` inner corners,
    the filter `candidates` on every burst, `resample` extra solves per calibration."""
    est = WorkEstimate()
    with PixelReader(index, cap_px) as reader:
        images = [rel for f in plan.files.values() for rel in f.images.values()]
        images += list(plan.intrinsics_images.values())
        add_images(est, (reader.pixels(rel) for rel in images))
        bursts = {f"{label}/{stop}": [reader.pixels(rel) for rel in rels]
                  for label, f in plan.files.items() for stop, rels in f.bursts.items()}
        bursts.update({f"{label}/{stop}": [reader.pixels(rel) for rel in rels]
                       for label, stops in plan.bursts.items() for stop, rels in stops.items()})
        add_bursts(est, bursts, candidates)
    add_calibration(est, len(images), corners, resample)
    return est


def check_plan(plan: ImportPlan, index: SourceIndex, settings: Settings, corners: int,
               raw_filters: Sequence[Mapping[str, object]] | None) -> WorkEstimate:
    """`estimate_plan` with the settings' limits, boards of `corners` inner corners and the candidates of
    `analysis.filters` (`raw_filters`; None: the default set); raises JobTooLargeError naming the limit passed."""
    limits = WorkLimits.of(settings)
    candidates = filt.DEFAULT_FILTERS if raw_filters is None else filt.parse_filters(raw_filters)
    est = estimate_plan(plan, index, corners, candidates, settings.resample, int(limits.max_image_megapixels * 1e6))
    est.check(limits, "the import" if plan.kind == "import" else "the extension")
    return est


def check_resolve(views: int, corners: int, settings: Settings) -> WorkEstimate:
    """The work of a re-solve from stored corners (`views` views of `corners` corners of every location it
    recomputes); raises JobTooLargeError when it passes VANTAGE_JOB_MAX_WORK_S."""
    est = WorkEstimate()
    add_calibration(est, views, corners, settings.resample)
    est.check(WorkLimits.of(settings), "the re-solve")
    return est
