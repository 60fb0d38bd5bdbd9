"""Blender extension entry point: the package proper is simplex_deform/ (DESIGN.md §2).

Blender imports this file as a package (`bl_ext.<repo>.simplex_deform`). Outside Blender it is
only ever picked up as a plain file, e.g. by pytest collecting the repository root of a clone in a
folder whose name is no Python identifier (`simplex-deform`): there it has no parent package, and
it must then define nothing rather than fail the whole collection.
"""

if __package__:
    from .simplex_deform import register, unregister

    __all__ = ["register", "unregister"]
