"""Subcommands of `maru`, one module each; heavy imports stay inside the command functions."""
