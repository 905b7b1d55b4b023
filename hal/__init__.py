"""Hardware abstraction layer: arm backends and skin sources. Imports drivers, never skind."""
