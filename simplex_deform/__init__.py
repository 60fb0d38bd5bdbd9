"""Simplex Deform: skeleton-driven mesh deformation by simplex transformations.

`core` is the method (numpy + scipy only); `blender` is the Blender layer. Importing this package
does not import bpy, so the core and the command line work without Blender.
"""


def register():
    from . import blender

    blender.register()


def unregister():
    from . import blender

    blender.unregister()
