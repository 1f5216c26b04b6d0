"""Example lab configurations (YAML), shipped with the package so `maru up` and `maru demo` find them."""
