"""maru-fleet: deployment service for the maru tabletop swarm."""
