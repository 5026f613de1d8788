"""Motion-planning solutions, one module per task: ``SOLUTIONS[env_id](env, solver)``.

Every module here that defines ``ENV_ID`` and ``solve(env, solver)`` is discovered, so a
new solution file needs no edit elsewhere.
"""

import importlib
import pkgutil

SOLUTIONS = {}
for _info in sorted(pkgutil.iter_modules(__path__), key=lambda m: m.name):
    _mod = importlib.import_module(f"{__name__}.{_info.name}")
    if hasattr(_mod, "ENV_ID") and hasattr(_mod, "solve"):
        SOLUTIONS[_mod.ENV_ID] = _mod.solve
