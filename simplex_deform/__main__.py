"""`python -m simplex_deform COMMAND ...` (see README.md); the same commands as
`blender -c simplex_deform ...` in an installed Blender."""

import sys

from .cli import main

if __name__ == "__main__":
    sys.exit(main())
