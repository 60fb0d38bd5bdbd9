"""The Blender layer: reads and writes Blender data, no linear algebra (DESIGN.md §2).

Each module registers its own classes or handlers, in this order (and the reverse to unregister);
the command line is also registered as `blender -c simplex_deform ...` (Blender 4.2+).
"""

import bpy

from . import fallback, handlers, interface, operators, properties

_MODULES = (properties, operators, interface, handlers, fallback)
_cli = []  # the handle of the registered command-line command


def register():
    for module in _MODULES:
        module.register()
    if hasattr(bpy.utils, "register_cli_command"):
        from ..cli import blender_command

        _cli.append(bpy.utils.register_cli_command("simplex_deform", blender_command))


def unregister():
    while _cli:
        bpy.utils.unregister_cli_command(_cli.pop())
    for module in reversed(_MODULES):
        module.unregister()
