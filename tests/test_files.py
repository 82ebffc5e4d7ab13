"""Whole-file writes: old content or the complete new one, and no temporary files left."""

from __future__ import annotations

from pathlib import Path

import pytest

from reachlab.files import replacing, write_atomically, write_bytes, write_text


def test_a_failed_write_keeps_the_old_file_and_leaves_nothing_behind(tmp_path: Path) -> None:
    target = tmp_path / "result.csv"
    write_text(target, "old\n")

    def half_then_fail(file) -> None:  # type: ignore[no-untyped-def]
        file.write("new, half of it")
        raise RuntimeError("killed mid-write")

    with pytest.raises(RuntimeError, match="mid-write"):
        write_atomically(target, half_then_fail, binary=False)
    assert target.read_text() == "old\n"
    assert [p.name for p in tmp_path.iterdir()] == ["result.csv"]
    write_bytes(target, b"new\n")
    assert target.read_bytes() == b"new\n"


def test_replacing_keeps_the_suffix_a_writer_needs(tmp_path: Path) -> None:
    target = tmp_path / "video.gif"
    with replacing(target, suffix=".gif") as temporary:
        assert temporary.suffix == ".gif" and temporary.parent == tmp_path
        temporary.write_bytes(b"GIF89a")
    assert target.read_bytes() == b"GIF89a"
    with pytest.raises(ValueError, match="no frames"), replacing(target) as temporary:
        temporary.write_bytes(b"partial")
        raise ValueError("no frames")
    assert target.read_bytes() == b"GIF89a"
    assert [p.name for p in tmp_path.iterdir()] == ["video.gif"]
