"""Reading ``torch.load(weights_only=True)`` errors."""

from __future__ import annotations


def refuses_a_global(error: str) -> bool:
    """Whether a weights-only unpickling error is about a refused global (code or an arbitrary object)."""
    return "GLOBAL" in error or "Unsupported global" in error or "global" in error.split("WeightsUnpickler", 1)[-1]
