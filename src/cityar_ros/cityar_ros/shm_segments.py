"""FastDDS shared-memory segments whose process is gone (issue #23).

Every FastDDS participant with the shared-memory transport (the project's profile:
``fastdds_profile.xml``, 16 MB) creates ``/dev/shm/fastrtps_<16 hex>`` and beside it the lock file
``fastrtps_<16 hex>_el``, which it holds locked (``flock``) while it lives and removes with the
segment when it closes. A process killed with SIGKILL (or crashing) removes neither: the segment
stays, 16 MB of memory-backed tmpfs, until someone deletes it. The lock tells a dead owner from a
live one (the kernel drops a dead process's ``flock``s); FastDDS's own ``fastdds shm clean`` uses
the same test. Segments younger than ``min_age_s`` are left alone, so a participant between
creating its lock file and locking it is never taken for dead. Ports (``fastrtps_port<N>``, shared
by the participants of a domain and reused) are not touched. ``segments_of`` names a live
process's own segments (the lock files it holds open), so that a supervisor (the launcher) removes
only those of its own children once they are dead.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import re
import time
from collections.abc import Iterable
from pathlib import Path

SHM_DIR = Path("/dev/shm")
_SEGMENT = re.compile(r"^fastrtps_[0-9a-f]{16}$")
DEFAULT_MIN_AGE_S = 10.0


def dead_segments(
    shm_dir: Path = SHM_DIR,
    min_age_s: float = DEFAULT_MIN_AGE_S,
    only: Iterable[Path] | None = None,
) -> list[Path]:
    """The FastDDS segments in ``shm_dir`` (of those only the ones in ``only`` when given: no
    other lock is even tried) whose lock file is held by no process and is older than
    ``min_age_s`` seconds; segments this user cannot open are skipped."""
    if only is not None:
        names = [p.name for p in only if Path(p).parent == shm_dir]
    else:
        try:
            names = os.listdir(shm_dir)
        except OSError:
            return []
    now = time.time()
    dead = []
    for name in sorted(set(names)):
        if not _SEGMENT.match(name):
            continue
        lock = shm_dir / f"{name}_el"
        try:
            if not (shm_dir / name).exists() or now - lock.stat().st_mtime < min_age_s:
                continue
        except OSError:
            continue  # no lock file: being created or removed, or not a FastDDS segment
        if not _is_locked(lock):
            dead.append(shm_dir / name)
    return dead


def remove_dead_segments(
    shm_dir: Path = SHM_DIR,
    min_age_s: float = DEFAULT_MIN_AGE_S,
    only: Iterable[Path] | None = None,
) -> list[Path]:
    """Delete the dead segments (``dead_segments``) with their lock files; returns the segments
    deleted. A process that still has one mapped keeps its mapping (unlinking a file does not
    unmap it)."""
    removed = []
    for segment in dead_segments(shm_dir, min_age_s, only):
        try:
            segment.unlink()
        except FileNotFoundError:
            pass
        except OSError:
            continue  # another user's (/dev/shm is sticky): not ours to delete
        with contextlib.suppress(OSError):
            segment.with_name(segment.name + "_el").unlink()
        removed.append(segment)
    return removed


def segments_of(pid: int, shm_dir: Path = SHM_DIR) -> set[Path]:
    """The FastDDS segments the live process ``pid`` created (their lock files are open in it);
    empty when it is gone or its descriptors cannot be read (Linux ``/proc``)."""
    own = set()
    try:
        fds = list(Path(f"/proc/{pid}/fd").iterdir())
    except OSError:
        return own
    for fd in fds:
        try:
            target = Path(os.readlink(fd))
        except OSError:
            continue
        if target.parent == shm_dir and target.name.endswith("_el"):
            segment = target.with_name(target.name[: -len("_el")])
            if _SEGMENT.match(segment.name):
                own.add(segment)
    return own


def _is_locked(lock: Path) -> bool:
    """Whether a process holds ``lock``; True when it cannot be checked (then it is kept)."""
    try:
        fd = os.open(lock, os.O_RDONLY)
    except OSError:
        return True
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        return True
    else:
        fcntl.flock(fd, fcntl.LOCK_UN)
        return False
    finally:
        os.close(fd)
