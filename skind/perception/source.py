"""The skin source of a resolved layout: the HAL's plain bus and unit specs."""

from __future__ import annotations

from typing import Any

from hal.skin import SkinBusSpec, SkinSource, UnitSpec
from skind.perception.layout import ResolvedLayout

__all__ = ["make_skin_source", "source_buses", "unit_specs"]


def unit_specs(resolved: ResolvedLayout, bus: int) -> tuple[UnitSpec, ...]:
    """Return the driver's ``UnitSpec`` of every unit on bus index ``bus``."""
    return tuple(
        UnitSpec(
            resolved.units[u].unit_id, resolved.units[u].n_sensors, resolved.units[u].first_index
        )
        for u in resolved.buses[bus].units
    )


def source_buses(resolved: ResolvedLayout) -> list[SkinBusSpec]:
    """Return the :class:`hal.skin.SkinSource` bus specs of a layout, in bus order."""
    return [
        SkinBusSpec(b.name, b.interface, b.channel, b.bitrate, unit_specs(resolved, b.index))
        for b in resolved.buses
    ]


def make_skin_source(
    resolved: ResolvedLayout, stale_after: float | None = None, **kwargs: Any
) -> SkinSource:
    """Build a (not yet opened) :class:`hal.skin.SkinSource`; kwargs are passed on.

    ``stale_after`` (s) defaults to the layout's.
    """
    stale = resolved.stale_after if stale_after is None else stale_after
    return SkinSource(source_buses(resolved), resolved.n_sensors, stale, **kwargs)
