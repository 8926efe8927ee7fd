"""The bottom layer: ROS 2 plumbing (process environment, spinning, conversions, bags, topic names) and the frame conventions (docs/CONVENTIONS.md)."""
