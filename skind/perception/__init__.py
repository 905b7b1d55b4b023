"""Skin perception: layout resolution, the localizer, the self filter and the perception stage."""
