"""What a policy folder declares: its :class:`MethodSpec` (name, builder, what its batches need)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Callable

if TYPE_CHECKING:
    from sgr.config import PolicyConfig, PolicyInputs
    from sgr.policies.base import KeyframePolicy

Builder = Callable[["PolicyConfig", "PolicyInputs"], "KeyframePolicy"]


@dataclass(frozen=True)
class MethodSpec:
    """One trainable method, the ``METHOD`` of its folder ``sgr/policies/<name>/__init__.py``.

    Attributes:
        name: the CLI id (``--method``).
        build: ``(conf, inputs) -> KeyframePolicy``: the model from its own settings (``model.policy``,
            an instance of ``config``) and the shared fields (:class:`~sgr.config.PolicyInputs`); the
            folder's ``__init__`` imports its model inside it, so that listing the methods imports no model.
        image_features: batches carry the frozen encoder's cached dense maps (``image_feats``)
            and, with language, sentence embeddings (``text_emb``).
        points: batches carry the cropped, resampled point cloud and its FPS / ball-query plan.
        images: batches carry the raw camera images and depths (``rgb``, ``depth``) and camera
            parameters, for methods that consume 2D views or voxelise themselves.
        semantic_branch: the model has SGR's learned semantic branch
            (:class:`~sgr.nn.semantic.SemanticBranch`), so ``augment.feat_drop`` applies to it.
        description: one line for ``--help``.
        weights: for methods built on pretrained weights that no package ships (``r3m``,
            ``pointnext-ulip``): the one-line message given when ``model.pretrained_weights``
            is not set; '' for methods that need none.
        config: the method's own configuration class (``configuration_<name>.py`` of its folder, a
            :class:`~sgr.config.PolicyConfig` dataclass: ``model.policy`` of its runs); None: the
            shared :class:`~sgr.config.PointPolicyConfig`.
    """

    name: str
    build: Builder
    image_features: bool = True
    points: bool = True
    images: bool = False
    semantic_branch: bool = False
    description: str = ""
    weights: str = ""
    config: type[PolicyConfig] | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise ValueError(f"MethodSpec.name must be a non-empty string, got {self.name!r}")
        if not callable(self.build):
            raise ValueError(f"MethodSpec {self.name!r}: build must be callable, got {self.build!r}")


class WeightsUnavailable(RuntimeError):
    """A method's pretrained weights are missing or unusable; the message is one line."""
