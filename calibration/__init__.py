"""Calibration models and fitting: wheels, projector, camera, table."""
