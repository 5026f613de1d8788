"""Run identity: what makes a command describe another run than the one a directory holds.

The trainer (``sgr.train``: the saved config against the command's), the protocol
(``eval.protocol``: ``protocol.json``) and the dataset builder (``demos.build_dataset``: the
parts' ``identity.json``) each resume the same run and refuse another, naming what differs
as ``'key: saved value -> this command's value'`` with :func:`differences`.
"""

from __future__ import annotations

from typing import Any, Iterable, Mapping


def flatten(d: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """Nested dicts as one level with dotted keys (``{"a": {"b": 1}} -> {"a.b": 1}``); tuples become
    lists, as a JSON round trip gives them back."""
    out: dict[str, Any] = {}
    for k, v in d.items():
        if isinstance(v, Mapping):
            out.update(flatten(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = list(v) if isinstance(v, tuple) else v
    return out


def differences(
    saved: Mapping[str, Any],
    fresh: Mapping[str, Any],
    keys: Iterable[str] | None = None,
    ignore: Iterable[str] = (),
) -> list[str]:
    """``'key: saved -> fresh'`` (values as ``repr``) for every key whose values differ, in the order
    of ``keys`` (default: ``fresh``'s keys), leaving out ``ignore``; a key one side lacks is None there."""
    skip = set(ignore)
    names = list(fresh) if keys is None else list(keys)
    return [
        f"{k}: {saved.get(k)!r} -> {fresh.get(k)!r}" for k in names if k not in skip and saved.get(k) != fresh.get(k)
    ]
