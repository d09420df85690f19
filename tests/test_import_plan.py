"""The import plan as pure functions over entry names: no file system, no zip — names and session.json bytes in,
a plan (or the error that names the entry) out."""

from __future__ import annotations

import json
from pathlib import Path, PurePosixPath

import pytest

from vantage.errors import InvalidInputError
from vantage.services.import_plan import (
    ImportPlan,
    Tree,
    check_tracker_stops,
    plan_extension,
    plan_import,
)
from vantage.services.manifest import parse_manifest

GOOD = {
    "name": "rail test", "board": {"cols": 11, "rows": 8, "square_mm": 15},
    "camera": {"name": "cam"},
    "locations": [{"label": "LOC1", "d_mm": 0}, {"label": "LOC2", "d_mm": 530, "exclude": ["02"],
                                                  "position_mm": [1.0, 2.0, 3.0]}],
}
NAMES = ["session.json", "tracker.csv", "LOC1/01.png", "LOC1/02.png", "LOC1/bursts/01/000.png",
         "LOC1/bursts/01/001.png", "LOC2/02.jpg", "LOC2/01.png", "notes.txt"]


def _names(names: list[str]) -> list[PurePosixPath]:
    return [PurePosixPath(n) for n in names]


def _manifest(**changes: object):
    return parse_manifest(json.dumps({**GOOD, **changes}).encode())


def test_a_plan_indexes_images_bursts_tracker_and_the_read_order() -> None:
    plan = plan_import(_names(NAMES), _manifest())
    assert [loc.label for loc in plan.locations] == ["LOC1", "LOC2"]
    assert plan.files["LOC1"].images == {"01": Path("LOC1/01.png"), "02": Path("LOC1/02.png")}
    assert plan.files["LOC1"].bursts == {"01": [Path("LOC1/bursts/01/000.png"), Path("LOC1/bursts/01/001.png")]}
    assert plan.files["LOC2"].images == {"01": Path("LOC2/01.png"), "02": Path("LOC2/02.jpg")}
    assert plan.tracker_csv == Path("tracker.csv") and plan.robot_csv is None
    # The tracker first, then the images location by location, then the bursts; a stray top-level file is
    # not read at all.
    assert [p.as_posix() for p in plan.read_order()] == [
        "tracker.csv", "LOC1/01.png", "LOC1/02.png", "LOC2/01.png", "LOC2/02.jpg",
        "LOC1/bursts/01/000.png", "LOC1/bursts/01/001.png"]
    assert [p.as_posix() for p in plan.image_files()] == [
        "LOC1/01.png", "LOC1/02.png", "LOC1/bursts/01/000.png", "LOC1/bursts/01/001.png", "LOC2/01.png",
        "LOC2/02.jpg"]


def test_a_plan_survives_its_json_round_trip() -> None:
    plan = plan_import(_names([*NAMES, "robot.csv"]), _manifest(robot={"rotation": "axis_angle_rad", "name": "UR10e"}))
    plan.entries = [("top/" + p.as_posix(), p.as_posix()) for p in plan.read_order()]
    again = ImportPlan.from_json(json.loads(json.dumps(plan.to_json())))
    assert again == plan
    assert again.locations[1].exclude == ["02"] and again.locations[1].position_mm == (1.0, 2.0, 3.0)
    assert again.locations[0].reference and not again.locations[1].reference


def test_a_plan_of_another_version_is_refused() -> None:
    data = plan_import(_names(NAMES), _manifest()).to_json()
    with pytest.raises(InvalidInputError, match="upload the session again"):
        ImportPlan.from_json({**data, "version": 0})


def test_robot_block_and_file_go_together() -> None:
    robot = {"rotation": "axis_angle_rad", "name": "UR10e"}
    plan = plan_import(_names([*NAMES, "robot.csv"]), _manifest(robot=robot))
    assert plan.robot_csv == Path("robot.csv") and plan.robot is not None and plan.robot.name == "UR10e"
    assert plan.read_order()[:2] == [Path("tracker.csv"), Path("robot.csv")]
    with pytest.raises(InvalidInputError, match="a robot is declared but there is no robot.csv"):
        plan_import(_names(NAMES), _manifest(robot=robot))
    with pytest.raises(InvalidInputError, match="robot.csv: session.json has no \"robot\" block"):
        plan_import(_names([*NAMES, "robot.csv"]), _manifest())


@pytest.mark.parametrize(("names", "needle"), [
    (["LOC1/01.png"], "location LOC2: folder LOC2/ is missing"),
    (["LOC1/01.png", "LOC2/02.png", "LOC3/01.png"], "folder LOC3/ is not a location of session.json"),
    (["LOC1/01.png", "LOC1/01.jpg", "LOC2/02.png"], "location LOC1: two images for stop '01' (01.jpg and 01.png)"),
    (["LOC1/01.png", "LOC1/notes.txt", "LOC2/02.png"], "LOC1/notes.txt: unsupported file"),
    (["LOC1/01.png", "LOC2/.keep"], "location LOC2: no images and no calibration file in LOC2/"),
    (["LOC1/01.png", "LOC1/calibration.yml", "LOC2/02.png"], "both images and calibration.yml"),
    (["LOC1/01.png", "LOC1/bursts/01/a.txt", "LOC2/02.png"], "LOC1/bursts/01/: not image files: a.txt"),
    (["LOC1/01.png", "LOC1/bursts/01.png", "LOC2/02.png"], "LOC1/bursts/01.png: expected a folder per stop"),
    (["LOC1/01.png", "LOC1/raw/01.png", "LOC2/02.png"], "LOC1/raw/: unexpected folder"),
    (["LOC1/01.png", "LOC1/01.png/x.png", "LOC2/02.png"], "names one path twice"),
    (["LOC1/01.png", "LOC1/01.png", "LOC2/02.png"], "names one path twice"),
    (["LOC1/01.png", "LOC1/bad name!.png", "LOC2/02.png"], "does not give a valid stop id"),
    (["LOC1/01.png", "LOC2/01.png"], "location LOC2 excludes stop(s) 02, which name no image in LOC2/"),
    (["LOC1/01.png", "LOC2/02.png", "intrinsics.yml"], "intrinsics.yml: intrinsics given but session.json "
                                                       "analysis.intrinsics is 'shared'"),
])
def test_layout_errors_name_the_entry(names: list[str], needle: str) -> None:
    with pytest.raises(InvalidInputError) as info:
        plan_import(_names(["session.json", *names]), _manifest())
    assert needle in str(info.value)


def test_hidden_folders_and_files_are_left_out() -> None:
    plan = plan_import(_names(["session.json", ".git/config", "LOC1/.DS_Store", "LOC1/01.png", "LOC2/02.png"]),
                       _manifest())
    assert plan.files["LOC1"].images == {"01": Path("LOC1/01.png")}


def test_file_mode_takes_an_intrinsics_file_or_image_set() -> None:
    file_mode = {"intrinsics": "file"}
    plan = plan_import(_names(["LOC1/01.png", "LOC2/02.png", "intrinsics.yml"]), _manifest(analysis=file_mode))
    assert plan.intrinsics_file == Path("intrinsics.yml") and plan.intrinsics_images == {}
    plan = plan_import(_names(["LOC1/01.png", "LOC2/02.png", "intrinsics/a.png", "intrinsics/b.png"]),
                       _manifest(analysis=file_mode))
    assert plan.intrinsics_images == {"a": Path("intrinsics/a.png"), "b": Path("intrinsics/b.png")}
    with pytest.raises(InvalidInputError, match="give one of intrinsics.yml or intrinsics/"):
        plan_import(_names(["LOC1/01.png", "LOC2/02.png", "intrinsics.yml", "intrinsics/a.png"]),
                    _manifest(analysis=file_mode))
    with pytest.raises(InvalidInputError, match="there is no intrinsics.yml"):
        plan_import(_names(["LOC1/01.png", "LOC2/02.png"]), _manifest(analysis=file_mode))


def test_an_extension_adds_locations_bursts_and_tracker_readings() -> None:
    extension = json.dumps({"locations": [{"label": "LOC3", "d_mm": 900}]}).encode()
    plan = plan_extension(_names(["session.json", "LOC3/01.png", "LOC3/02.png", "LOC1/bursts/02/000.png",
                                  "tracker.csv"]), extension, {"LOC1", "LOC2"})
    assert plan.kind == "extend" and [loc.label for loc in plan.locations] == ["LOC3"]
    assert plan.bursts == {"LOC1": {"02": [Path("LOC1/bursts/02/000.png")]}}
    assert [p.as_posix() for p in plan.read_order()] == ["tracker.csv", "LOC3/01.png", "LOC3/02.png",
                                                         "LOC1/bursts/02/000.png"]
    assert [p.as_posix() for p in plan.image_files()] == ["LOC3/01.png", "LOC3/02.png", "LOC1/bursts/02/000.png"]


@pytest.mark.parametrize(("names", "manifest", "needle"), [
    (["LOC1/03.png"], None, "LOC1/: location LOC1 exists; only bursts/ may be added"),
    (["LOC9/01.png"], None, "folder LOC9/ is neither a location of the session (LOC1, LOC2)"),
    (["notes.txt"], None, "the extension holds nothing to add"),
    (["LOC1/01.png"], {"locations": [{"label": "LOC1", "d_mm": 1}]}, "location(s) LOC1 exist already"),
    ([], {"locations": [{"label": "LOC3", "d_mm": 1}]}, "location(s) LOC3 declared in session.json have no folder"),
    (["robot.csv"], None, "robot.csv: session.json has no \"robot\" block"),
    ([], GOOD, "this is a full session 'rail test'"),
])
def test_extension_errors_name_the_entry(names: list[str], manifest: dict | None, needle: str) -> None:
    data = json.dumps(manifest).encode() if manifest is not None else None
    with pytest.raises(InvalidInputError) as info:
        plan_extension(_names(names + (["session.json"] if data else [])), data, {"LOC1", "LOC2"})
    assert needle in str(info.value)


def test_an_extension_robot_csv_may_use_the_stored_convention() -> None:
    plan = plan_extension(_names(["robot.csv"]), None, {"LOC1"}, stored_robot_rotation="axis_angle_rad")
    assert plan.robot_csv == Path("robot.csv") and plan.robot is None


def test_one_tracker_check_names_the_unmatched_stops() -> None:
    check_tracker_stops(["01", "02"], {"01", "02", "03"})
    check_tracker_stops(["77"], set())  # no images to match (calibration files only): nothing to check
    with pytest.raises(InvalidInputError, match=r"tracker.csv: stop\(s\) 77, 78 match no image of any location "
                                                r"\(stops with images: 01, 02\)"):
        check_tracker_stops(["01", "77", "78"], {"01", "02"})


def test_the_tree_lists_a_folder_sorted_and_tells_files_from_folders() -> None:
    tree = Tree(_names(["b/2.png", "b/1.png", "a.txt", "b/c/3.png"]))
    assert tree.children("") == [("a.txt", False), ("b", True)]
    assert tree.children("b") == [("1.png", False), ("2.png", False), ("c", True)]
    assert tree.is_file("a.txt") and tree.is_dir("b/c") and not tree.is_file("b") and not tree.is_dir("z")
