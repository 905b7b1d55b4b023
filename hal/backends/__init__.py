"""HAL backends, imported lazily through hal.registry; their options in hal.backends.options."""
