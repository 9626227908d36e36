"""The console commands, one module each (``riskcvar-<name>``, or ``python -m
riskcvar.commands.<name>``): arguments in, the library's functions called, one line out on a
failure (``riskcvar.cli``). Nothing else lives here, and no library module imports from here.

Importing this package sets ``OMP_WAIT_POLICY=PASSIVE`` when it is unset, before any command
imports torch: idle OpenMP threads then sleep instead of spinning, which on a shared 2-core
machine made training ~6x and the eager network ~15x faster. The OpenMP runtime reads the
variable once, when torch loads it.
"""

import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
