"""Drivers: the processes that own the robots (serial cradles) and what they share (limits, watchdog)."""
