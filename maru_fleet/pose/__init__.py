"""Pose server: raw robot reports in, one fleet snapshot of observable states out per tick."""
