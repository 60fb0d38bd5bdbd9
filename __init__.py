"""Blender extension entry point: the package proper is simplex_deform/ (DESIGN.md §2)."""

from .simplex_deform import register, unregister

__all__ = ["register", "unregister"]
