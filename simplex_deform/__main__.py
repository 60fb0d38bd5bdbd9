"""`python -m simplex_deform COMMAND ...` (see README.md); the same commands as
`blender -c simplex_deform ...` in an installed Blender."""

import os
import sys

from .cli import main


def leave(code):
    """Exit with `code`. Blender 4.2 as a Python module (bpy 4.2.x) crashes with SIGSEGV at
    interpreter exit once a property with a Python update or poll callback was ever registered
    (measured; 5.0 and 5.2 do not), so under bpy older than 4.5 the process leaves without
    running the interpreter's exit (after flushing what it printed)."""
    bpy = sys.modules.get("bpy")
    if bpy is not None and bpy.app.version < (4, 5, 0):
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)
    sys.exit(code)


if __name__ == "__main__":
    leave(main())
