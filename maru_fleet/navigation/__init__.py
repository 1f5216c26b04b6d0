"""Navigation: winding numbers, robot models, the MPC Controller, the Planner, baselines."""
