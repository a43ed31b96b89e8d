"""``python -m stack.cli``: as the console script, without the working directory on the
import path (``python -m`` puts it first), so a user's own ``drivers/`` (or any folder named
like an installed package) cannot stand in for spray-stack's. Run from the source tree
itself, the tree is what is meant and stays."""

import os
import sys
from pathlib import Path

import stack

_here = Path(stack.__file__).resolve().parent.parent
if sys.path and sys.path[0] in ("", os.getcwd()) and Path.cwd().resolve() != _here:
    del sys.path[0]

from stack.cli import main  # noqa: E402

sys.exit(main())
