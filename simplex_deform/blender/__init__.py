"""The Blender layer: reads and writes Blender data, no linear algebra (DESIGN.md §2).

Each module registers its own classes or handlers, in this order (and the reverse to unregister).
"""

from . import handlers, interface, operators, properties

_MODULES = (properties, operators, interface, handlers)


def register():
    for module in _MODULES:
        module.register()


def unregister():
    for module in reversed(_MODULES):
        module.unregister()
