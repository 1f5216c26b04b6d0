"""Training of the winding-number Planner: PPO with a centralised critic on the batch simulator."""
