"""The one error type of cityar_ros; boundaries (CLI, nodes) turn it into a message."""

from __future__ import annotations


class RosError(Exception):
    """A user-facing failure of the plumbing: an unknown message type, a malformed camera model,
    an undecodable image; the message says what and where."""
