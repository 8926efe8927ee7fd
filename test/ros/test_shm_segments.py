"""Dead FastDDS shared-memory segments (no ROS, a folder standing in for /dev/shm): a segment whose
lock file nobody holds is dead, one held (by a live participant) or too young is kept, ports and
other files are never touched."""

from __future__ import annotations

import fcntl
import os
import time
from pathlib import Path

from cityar_ros.shm_segments import dead_segments, remove_dead_segments


def _segment(shm: Path, name: str, age_s: float = 60.0) -> Path:
    segment, lock = shm / name, shm / f"{name}_el"
    segment.write_bytes(b"\0" * 64)
    lock.touch()
    then = time.time() - age_s
    os.utime(lock, (then, then))
    return segment


def test_only_unlocked_old_segments_are_dead_and_removed(tmp_path: Path) -> None:
    dead = _segment(tmp_path, "fastrtps_0123456789abcdef")
    alive = _segment(tmp_path, "fastrtps_fedcba9876543210")
    young = _segment(tmp_path, "fastrtps_00000000000000aa", age_s=1.0)
    (tmp_path / "fastrtps_00000000000000bb").write_bytes(b"")  # no lock file: left alone
    port = _segment(tmp_path, "fastrtps_port7000")
    (tmp_path / "sem.fastrtps_port7000_mutex").touch()
    other = tmp_path / "something_else"
    other.touch()
    holder = os.open(tmp_path / f"{alive.name}_el", os.O_RDONLY)
    try:
        fcntl.flock(holder, fcntl.LOCK_EX | fcntl.LOCK_NB)  # as a live participant holds it

        assert dead_segments(tmp_path) == [dead]
        assert dead_segments(tmp_path, min_age_s=0.0) == [young, dead]
        assert dead_segments(tmp_path, min_age_s=0.0, only=[alive, young]) == [young]
        assert remove_dead_segments(tmp_path, min_age_s=0.0, only=[young]) == [young]
        assert remove_dead_segments(tmp_path) == [dead]
    finally:
        os.close(holder)
    left = sorted(p.name for p in tmp_path.iterdir())
    assert left == sorted(
        [
            "fastrtps_00000000000000bb",
            alive.name,
            f"{alive.name}_el",
            port.name,
            f"{port.name}_el",
            "sem.fastrtps_port7000_mutex",
            "something_else",
        ]
    )
    # Its holder gone (the process died), the segment is dead.
    assert dead_segments(tmp_path) == [alive]
    assert dead_segments(tmp_path / "missing") == []
