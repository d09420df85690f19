"""The reader's one `json.loads` of every view's pose texts gives what parsing each text alone gives."""

from __future__ import annotations

import json

import pytest

from vantage_viewer.reader import _loads, _loads_all


def test_all_texts_parsed_at_once_equal_each_parsed_alone() -> None:
    texts = ["[0.1, -2.5e-300, 1e400]", None, "[-0.0, 3, 0.30000000000000004]", "null", "[]",
             json.dumps([1 / 3, -1e-7, 12345.678901234567])]
    together = _loads_all(texts)
    alone = [_loads(t) for t in texts]
    assert repr(together) == repr(alone)  # the same floats to the bit (repr), −0.0 and inf as well


@pytest.mark.parametrize("texts", [["1, 2", "[3]"], ["[1", "2]"], ["[1]", ""]])
def test_texts_that_are_not_one_value_each_fail_as_alone(texts) -> None:
    with pytest.raises(json.JSONDecodeError):
        [_loads(t) for t in texts]
    with pytest.raises(json.JSONDecodeError):
        _loads_all(texts)
