"""Python message classes by ROS type name, without rosidl_runtime_py (not on PyPI)."""

from __future__ import annotations

import importlib

from cityar_ros.errors import RosError


def message_class(type_name: str) -> type:
    """The rclpy message class of ``pkg/msg/Name`` (also accepts ``pkg/Name``)."""
    parts = type_name.split("/")
    if len(parts) == 2:
        parts = [parts[0], "msg", parts[1]]
    if len(parts) != 3:
        raise RosError(f"not a ROS message type name: {type_name!r}")
    pkg, kind, name = parts
    try:
        return getattr(importlib.import_module(f"{pkg}.{kind}"), name)
    except (ModuleNotFoundError, AttributeError):
        raise RosError(
            f"message type {type_name} is not installed in this environment "
            f"(no Python module {pkg}.{kind} with {name})"
        ) from None
