"""Offscreen overlay renderer, picking and rerun logging."""
