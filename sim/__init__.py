"""Simulation: batch environments, instances, evaluation, the simulated driver, training."""
