"""Message types for reading and writing bags: ROS 2 Jazzy's, plus the interface packages this
project builds into the venv (cityar_msgs, tf2_msgs), registered from their installed .msg files so
that a recorded bag embeds the same definitions (and type hashes) as rosidl generates."""

from __future__ import annotations

import sys
from functools import cache
from pathlib import Path

from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

# Installed by scripts/setup.sh into the venv prefix (share/<pkg>/msg/*.msg).
PROJECT_INTERFACE_PACKAGES = ("tf2_msgs", "cityar_msgs")


@cache
def project_typestore() -> Typestore:
    """Jazzy's typestore with the project's interface packages added."""
    store = get_typestore(Stores.ROS2_JAZZY)
    share = Path(sys.prefix) / "share"
    types: dict = {}
    for pkg in PROJECT_INTERFACE_PACKAGES:
        for msg_file in sorted((share / pkg / "msg").glob("*.msg")):
            types.update(get_types_from_msg(msg_file.read_text(), f"{pkg}/msg/{msg_file.stem}"))
    store.register(types)
    return store
