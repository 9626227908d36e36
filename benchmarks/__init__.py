"""Benchmarks, one module each, run from the checkout's root as ``python -m benchmarks.<name>``
(the make targets ``bench-*`` and ``timing``); their shared timing helpers are in
``benchmarks.common``. Importing the package sets ``OMP_WAIT_POLICY=PASSIVE`` when it is unset,
before torch loads (as ``riskcvar.commands`` does): spinning idle OpenMP threads otherwise
distort every figure on a shared machine."""

import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
