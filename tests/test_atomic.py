"""The one atomic-write helper (traversability/atomic.py) that every output goes through."""
from __future__ import annotations

import json
import stat

import pytest

from traversability.atomic import atomic_path, atomic_write_json, atomic_write_text


def test_a_failed_write_leaves_the_old_file_and_no_temporary(tmp_path):
    target = tmp_path / "table.md"
    atomic_write_text(target, "old\n")
    with pytest.raises(RuntimeError):
        with atomic_path(target) as tmp:
            tmp.write_text("half of the new")
            raise RuntimeError("interrupted")
    assert target.read_text() == "old\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["table.md"]


def test_temporary_keeps_the_suffix_and_the_result_is_world_readable(tmp_path):
    target = tmp_path / "sub" / "plot.png"  # the folder is created
    with atomic_path(target) as tmp:
        assert tmp.suffix == ".png" and tmp.parent == target.parent
        tmp.write_bytes(b"\x89PNG")
    assert target.read_bytes() == b"\x89PNG"
    assert stat.S_IMODE(target.stat().st_mode) == 0o644


def test_json_numbers_through_float(tmp_path):
    import numpy as np

    atomic_write_json(tmp_path / "s.json", {"x": np.float32(1.5), "n": 3})
    assert json.loads((tmp_path / "s.json").read_text()) == {"x": 1.5, "n": 3}
