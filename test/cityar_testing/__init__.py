"""Helpers the tests and benchmarks share: simulated motions and sensor data, door scenes, a
bridge harness, node processes, bag fixtures, overlay scenes, reference readers of CityGML."""
