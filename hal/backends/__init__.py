"""HAL backends, imported lazily through hal.registry."""
