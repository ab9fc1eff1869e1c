"""Tests of camera calibration (ruanvision.calibrate)."""
