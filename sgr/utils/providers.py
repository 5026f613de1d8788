"""Late-bound providers: a lower floor of ``sgr`` asks for what a higher one supplies, without
importing it.

:mod:`sgr.config` (below the policies) reads a method's own configuration class from a registry that
the method registry (:mod:`sgr.policies`, above it) fills when it discovers the policy folders. The
package facade (``sgr/__init__.py``, above both) names the provider: ``provide("methods", f)``, and
``sgr.config`` calls ``require("methods")`` before a lookup. So every arrow between the floors points
down (``tests/test_layering.py``) and a configuration still finds every method, a folder added by
``$SGR_POLICY_PACKAGES`` included, whoever imported it first.
"""

from __future__ import annotations

from typing import Callable

_PROVIDERS: dict[str, Callable[[], None]] = {}


def provide(name: str, provider: Callable[[], None]) -> None:
    """Register ``provider`` (a call that fills a registry, idempotent) under ``name``."""
    _PROVIDERS[name] = provider


def require(name: str) -> bool:
    """Run the provider of ``name`` (False when none is registered: a registry that stays as it is)."""
    provider = _PROVIDERS.get(name)
    if provider is None:
        return False
    provider()
    return True
