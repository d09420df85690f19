"""The real data carried in tests/data: every file matches its SHA256SUMS, and shared_path reads the copy."""

from __future__ import annotations

import hashlib

import pytest

from tests.conftest import TEST_DATA_DIR, shared_path

CARRIED_SETS = ["opencv-left"]


@pytest.mark.parametrize("name", CARRIED_SETS)
def test_carried_set_matches_its_checksums(name: str) -> None:
    folder = TEST_DATA_DIR / name
    lines = (folder / "SHA256SUMS").read_text().split("\n")
    listed = {}
    for line in filter(None, lines):
        digest, filename = line.split(maxsplit=1)
        listed[filename.lstrip("*")] = digest
    assert len(listed) >= 26
    for filename, digest in listed.items():
        assert hashlib.sha256((folder / filename).read_bytes()).hexdigest() == digest, filename
    for note in ("PROVENANCE.md", "LICENSE-NOTE.md"):
        assert (folder / note).stat().st_size > 0


def test_shared_path_prefers_the_in_repo_copy() -> None:
    assert shared_path("datasets", "opencv-left") == TEST_DATA_DIR / "opencv-left"
    assert shared_path("datasets", "opencv-left", "left01.jpg") == TEST_DATA_DIR / "opencv-left" / "left01.jpg"


def test_shared_path_skips_naming_a_set_that_is_absent(monkeypatch: pytest.MonkeyPatch, tmp_path) -> None:
    import tests.conftest as conftest

    monkeypatch.setattr(conftest, "SHARED_DIR", tmp_path)
    with pytest.raises(pytest.skip.Exception, match="datasets/no-such-set"):
        conftest.shared_path("datasets", "no-such-set", "x.jpg")
