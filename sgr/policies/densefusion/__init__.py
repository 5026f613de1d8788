"""``densefusion``: SGR whose frozen 2D encoder is replaced by a same-shaped CNN trained from scratch.

The model: :mod:`sgr.policies.densefusion.modeling_densefusion`."""

from __future__ import annotations

from typing import TYPE_CHECKING

from sgr.policies.spec import MethodSpec

if TYPE_CHECKING:
    from sgr.config import PolicyConfig, PolicyInputs
    from sgr.policies.base import KeyframePolicy


def build(conf: PolicyConfig, inputs: PolicyInputs) -> KeyframePolicy:
    from sgr.policies.densefusion import modeling_densefusion

    return modeling_densefusion.build(conf, inputs)


METHOD = MethodSpec(
    name="densefusion",
    image_features=False,
    points=True,
    images=True,
    description="SGR with its frozen encoder replaced by a same-shaped CNN trained from scratch",
    build=build,
    semantic_branch=True,
)
