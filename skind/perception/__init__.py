"""Skin perception: the layout, the localizer (readings to base-frame points), the self filter."""
