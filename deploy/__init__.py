"""The `maru` command, process launcher and lab configurations."""
