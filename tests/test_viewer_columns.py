"""`vantage_viewer.columns` makes the same components as rerun's archetypes: descriptor, arrow type and values,
for every kind of component the scene sends through it (a rerun upgrade that changes one fails here)."""

from __future__ import annotations

import gc
import weakref

import numpy as np
import pytest
import rerun as rr

from vantage_viewer.columns import any_values, batches, columns
from vantage_viewer.palette import packed, packed_rows, radii

RNG = np.random.default_rng(6)
ROTATIONS = RNG.normal(size=(4, 3, 3))
POINTS = RNG.normal(size=(7, 3)) * 1e3
COLOR = np.array([214, 39, 40], dtype=np.uint8)
RGB = RNG.integers(0, 256, (7, 3), dtype=np.uint8)
TRIANGLES = np.array([[0, 1, 2], [2, 3, 4]], np.uint32)


def described(archetype_batches: list) -> list[tuple[str, str | None, str | None, object]]:
    return [(b.component_descriptor().component, b.component_descriptor().component_type,
             b.component_descriptor().archetype, b.as_arrow_array()) for b in archetype_batches]


def assert_same(ours: list, theirs: list) -> None:
    a, b = described(ours), described(theirs)
    assert [x[:3] for x in a] == [x[:3] for x in b]
    for x, y in zip(a, b, strict=True):
        assert x[3].type == y[3].type, x[0]
        assert repr(x[3].to_pylist()) == repr(y[3].to_pylist()), x[0]  # NaN, −0.0 and all: the same values


CASES = [
    (rr.Points3D, dict(positions=POINTS, radii=radii(1.5), colors=packed(COLOR), labels=["a", "b"] * 3 + ["c"],
                       show_labels=[False]),
     lambda: rr.Points3D(POINTS, radii=radii(1.5), colors=packed(COLOR), labels=["a", "b"] * 3 + ["c"],
                         show_labels=False)),
    (rr.Transform3D, dict(translation=POINTS[0], mat3x3=ROTATIONS[0].T),
     lambda: rr.Transform3D(translation=POINTS[0], mat3x3=ROTATIONS[0])),
    (rr.Pinhole, dict(image_from_camera=np.array([[800.0, 0.3, 320.5], [0, 801.0, 240.25], [0, 0, 1]]).T,
                      resolution=np.array([640, 480], np.float32),
                      camera_xyz=rr.components.ViewCoordinatesBatch(rr.ViewCoordinates.RDF).as_arrow_array(),
                      image_plane_distance=[123.456789], color=packed(COLOR)),
     lambda: rr.Pinhole(image_from_camera=np.array([[800.0, 0.3, 320.5], [0, 801.0, 240.25], [0, 0, 1]]),
                        resolution=np.array([640, 480], np.float32), camera_xyz=rr.ViewCoordinates.RDF,
                        image_plane_distance=123.456789, color=COLOR)),
    (rr.Mesh3D, dict(vertex_positions=POINTS, triangle_indices=TRIANGLES, vertex_colors=packed_rows(RGB)),
     lambda: rr.Mesh3D(vertex_positions=POINTS, triangle_indices=TRIANGLES, vertex_colors=RGB)),
    (rr.LineStrips3D, dict(strips=POINTS[:6].reshape(2, 3, 3), colors=packed(COLOR), radii=radii(0.5)),
     lambda: rr.LineStrips3D(POINTS[:6].reshape(2, 3, 3), colors=packed(COLOR), radii=radii(0.5))),
    (rr.SeriesLines, dict(colors=packed(COLOR), names=["LOC1"]),
     lambda: rr.SeriesLines(colors=packed(COLOR), names=["LOC1"])),
]


@pytest.mark.parametrize("archetype, values, theirs", CASES, ids=[c[0].__name__ for c in CASES])
def test_batches_equal_the_archetypes_components(archetype, values, theirs) -> None:
    assert_same(batches(archetype, **values), theirs().as_component_batches())


def test_columns_equal_the_archetypes_columns() -> None:
    n = 4
    lengths = [3, 0, 2, 2]
    positions = RNG.normal(size=(7, 2)) * 100
    ours = columns(rr.Points2D, {"positions": lengths}, positions=positions, colors=packed(COLOR, n),
                   radii=np.full(n, 2.0, np.float32), draw_order=np.full(n, 3.0, np.float32))
    theirs = [c.partition(lengths) if c.component_descriptor().component == "Points2D:positions" else c
              for c in rr.Points2D.columns(positions=positions, colors=packed(COLOR, n),
                                           radii=np.full(n, 2.0, np.float32), draw_order=np.full(n, 3.0, np.float32))]
    assert_same(ours, theirs)
    ours = columns(rr.Transform3D, translation=POINTS[:4], mat3x3=np.transpose(ROTATIONS, (0, 2, 1)))
    assert_same(ours, list(rr.Transform3D.columns(translation=POINTS[:4], mat3x3=ROTATIONS)))
    blobs = [b"\x89PNG", b"", b"\xff\xd8\xff"]
    ours = columns(rr.EncodedImage, {"blob": [1, 1, 1, 0], "media_type": [1, 1, 1, 0]},
                   blob=rr.components.BlobBatch(blobs).as_arrow_array(), media_type=["image/png"] * 3,
                   draw_order=np.zeros(n, np.float32))
    theirs = [c.partition([1, 1, 1, 0]) if c.component_descriptor().component != "EncodedImage:draw_order" else c
              for c in rr.EncodedImage.columns(blob=blobs, media_type=["image/png"] * 3,
                                               draw_order=np.zeros(n, np.float32))]
    assert_same(ours, theirs)
    ours = columns(rr.Scalars, scalars=np.array([0.1, -2.5, np.nan]))
    assert_same(ours, list(rr.Scalars.columns(scalars=np.array([0.1, -2.5, np.nan]))))


def test_any_values_equal_rerun_any_values() -> None:
    values = {"stop_id": ["01", "02", "10"], "cam_from_board_R": ROTATIONS[:3].reshape(-1),
              "d_mm": np.array([1250.5], dtype=np.float64)}
    assert_same(any_values(**values), rr.AnyValues(**values).as_component_batches())


def test_a_batch_is_freed_without_the_cyclic_collector() -> None:
    """No reference cycle: hundreds of batches a build would otherwise wait for (and trigger) the collector."""
    makers = (lambda: batches(rr.Points3D, positions=POINTS)[0], lambda: any_values(d_mm=np.array([1.0]))[0])
    gc.disable()
    try:
        for make in makers:
            ref = weakref.ref(make())  # the batch's last reference is gone when make() returns
            assert ref() is None
    finally:
        gc.enable()
