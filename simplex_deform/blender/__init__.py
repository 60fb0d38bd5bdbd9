"""The Blender layer: reads and writes Blender data, no linear algebra (DESIGN.md §2).

Properties, operators, panels and handlers register here (issue: the extension).
"""

_MODULES = ()


def register():
    for module in _MODULES:
        module.register()


def unregister():
    for module in reversed(_MODULES):
        module.unregister()
