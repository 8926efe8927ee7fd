"""The phone simulator: a phone's camera, IMU, magnetometer and GNSS rendered from a city model, with ground truth."""
