"""What a method asks of the data pipeline, as the datasets and caches read it."""

from __future__ import annotations

from typing import Protocol


class BatchNeeds(Protocol):
    """What a method's batches carry; a method's :class:`~sgr.policies.spec.MethodSpec` is one (the data
    floor reads these three flags and imports no policy).

    Attributes:
        image_features: the frozen encoder's cached dense maps (and, with language, sentence embeddings).
        points: the cropped, resampled point cloud and its FPS / ball-query plan.
        images: the raw camera images, depths and camera parameters.
    """

    @property
    def image_features(self) -> bool: ...

    @property
    def points(self) -> bool: ...

    @property
    def images(self) -> bool: ...
