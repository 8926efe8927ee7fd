"""Errors of the live-graph package (launcher, bags, nodes); messages say what failed and where."""


class TrackerError(Exception):
    """A user-facing failure in cityar_tracker: bad config, unreadable bag, unknown topic type."""
