"""A recording already at the render node's path is moved aside, never truncated: numbered
names in order, an empty file left to be overwritten."""

from __future__ import annotations

from pathlib import Path

from cityar_render.recording_rotation import keep_previous_recording


def test_existing_recordings_are_kept_under_numbered_names(tmp_path: Path) -> None:
    rrd = tmp_path / "live.rrd"
    assert keep_previous_recording(rrd) is None
    rrd.write_bytes(b"first")
    assert keep_previous_recording(rrd) == tmp_path / "live.1.rrd"
    assert not rrd.exists()
    rrd.write_bytes(b"second")
    assert keep_previous_recording(rrd) == tmp_path / "live.2.rrd"
    assert (tmp_path / "live.1.rrd").read_bytes() == b"first"
    assert (tmp_path / "live.2.rrd").read_bytes() == b"second"
    rrd.write_bytes(b"")
    assert keep_previous_recording(rrd) is None and rrd.exists()
