"""Recording the fleet's bus to MCAP (readable in Foxglove) and reading recordings back."""
