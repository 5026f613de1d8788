"""``torch.compile`` for a policy's encoder, falling back to eager in one line where it cannot compile.

``sgr.train --compile`` (``train.compile``) compiles the policy's :meth:`encode` (the networks: nearly
all of a step) with ``torch.compile``; the heads, losses and decoding around it stay eager. The first
step pays the compilation (measured on the development machine's 2-core AMD EPYC: 75 s for the `cpu`
SGRv2 step, which then ran 0.299 s against 0.323 s eager in bf16, one thread: 7%), so it is off by
default and pays on long runs (docs/benchmarks.md). Where the machine has no working compiler
(no C++ toolchain for inductor's CPU code, an unsupported backend), the first call says so in one
line and the run goes on eagerly.
"""

from __future__ import annotations

import sys
from typing import Any, Callable

import torch


def _compile_failures() -> tuple[type[BaseException], ...]:
    """The exceptions that mean "this machine cannot compile this", not a bug in the model."""
    kinds: list[type[BaseException]] = [OSError]
    try:
        from torch._dynamo import exc as dynamo_exc

        kinds += [dynamo_exc.BackendCompilerFailed, dynamo_exc.Unsupported, dynamo_exc.InternalTorchDynamoError]
    except (ImportError, AttributeError):
        pass
    try:
        from torch._inductor import exc as inductor_exc

        kinds += [k for k in (getattr(inductor_exc, n, None) for n in ("CppCompileError", "InductorError")) if k]
    except ImportError:
        pass
    return tuple(kinds)


def compile_encoder(policy: torch.nn.Module, prog: str = "sgr.train") -> bool:
    """Replace ``policy.encode`` by its ``torch.compile``-d version (eager after a failure, said once
    on stderr). Returns False when ``torch.compile`` itself is unavailable (nothing changed)."""
    eager: Callable[..., Any] = policy.encode
    try:
        compiled = torch.compile(eager, dynamic=False)
    except Exception as e:  # noqa: BLE001 - torch.compile refuses this interpreter or platform at once
        print(f"{prog}: torch.compile is unavailable here ({type(e).__name__}: {e}); running eagerly", file=sys.stderr)
        return False
    failures = _compile_failures()
    state = {"compiled": True}

    def encode(*args: Any, **kwargs: Any) -> Any:
        if state["compiled"]:
            try:
                return compiled(*args, **kwargs)
            except failures as e:
                state["compiled"] = False
                first = (str(e).strip().splitlines() or [""])[0][:200]
                print(
                    f"{prog}: torch.compile failed on this machine ({type(e).__name__}: {first}); "
                    "running eagerly (drop --compile to skip the attempt)",
                    file=sys.stderr,
                )
        return eager(*args, **kwargs)

    policy.encode = encode
    policy.compiled = state
    return True
