"""The observation contract of ``predict_action``: what a caller passes, checked at the boundary.

One observation is a mapping with, for every camera ``<cam>`` the policy was trained with
(``policy.cfg.data.cameras``):

=============================  =========================  =============================================
key                            shape / dtype              meaning
=============================  =========================  =============================================
``obs/<cam>/rgb``              (H, W, 3) uint8            colour image, RGB order, 0..255
``obs/<cam>/depth``            (H, W) float, metres       camera-frame z per pixel; 0 (or NaN/inf) = no
                                                          return. Integer depth (e.g. uint16 millimetres)
                                                          only with ``depth_scale`` (metres per unit,
                                                          0.001 for millimetres)
``obs/<cam>/intrinsic_cv``     (3, 3) float               OpenCV intrinsics of this image (pixel corners
                                                          at integers: pixel (0, 0) spans [0, 1]^2)
``obs/<cam>/extrinsic_cv``     (3, 4) or (4, 4) float     world -> camera ``[R | t]``, OpenCV axes (x right,
                                                          y down, z forward); metres
``proprio``                    (4,) float                 gripper open (0/1), the two finger joint
                                                          positions (m), the decision's timestep feature
                                                          (``sgr.data.keys.normalized_timestep``)
``instruction``                str                        the task's instruction (required by methods
                                                          with language; ignored by the others)
=============================  =========================  =============================================

A batch has a leading ``B`` on every array and a list of ``B`` instructions. ``H x W`` may be
any size and may differ between cameras: each image is centre-cropped to the aspect ratio of
the camera size the policy was trained with, resized to it by nearest neighbour (RGB and depth
alike, so no depth is invented between surfaces) and its intrinsics corrected for both: the
crop-and-resize of the paper's real-robot experiments (Appendix D: 1280 x 720 -> 720 x 720 ->
256 x 256). Each mismatch is one ``ValueError`` naming the key, what was expected and what came.
"""

from __future__ import annotations

from typing import Any, Mapping, Sequence

import numpy as np

from sgr.data import keys

MAX_DEPTH_M = 100.0
"""float depth beyond this many metres is taken for another unit (millimetres) and refused"""


class ObservationError(ValueError):
    """An observation that breaks the contract; the message names the key, the expectation and the value."""


def _describe(a: Any) -> str:
    if isinstance(a, np.ndarray):
        return f"{a.dtype} array of shape {a.shape}"
    return type(a).__name__


def _array(obs: Mapping[str, Any], key: str, expected: str) -> np.ndarray:
    if key not in obs:
        raise ObservationError(f"observation has no {key!r}: expected {expected}")
    v = obs[key]
    if hasattr(v, "detach") and hasattr(v, "cpu"):  # a torch tensor
        v = v.detach().cpu().numpy()
    if not isinstance(v, np.ndarray):
        if isinstance(v, (list, tuple)):
            v = np.asarray(v)
        else:
            raise ObservationError(f"{key}: expected {expected}, got {_describe(v)}")
    return v


def _shape(key: str, a: np.ndarray, tail: tuple[int | None, ...], batched: bool, expected: str) -> None:
    want = len(tail) + (1 if batched else 0)
    ok = a.ndim == want and all(t is None or s == t for s, t in zip(a.shape[-len(tail) :], tail))
    if not ok:
        raise ObservationError(
            f"{key}: expected {expected}{' with a leading batch dim' if batched else ''}, got {_describe(a)}"
        )


def conform_observation(
    obs: Mapping[str, Any],
    cameras: Sequence[str],
    camera_size: tuple[int, int] | None,
    *,
    language: bool,
    depth_scale: float | None = None,
) -> tuple[dict[str, Any], bool]:
    """Check ``obs`` against the contract and bring it to the trained layout.

    Args:
        obs: one observation or a batch (see the module docstring).
        cameras: the cameras the policy reads. camera_size: (H, W) they were trained at (None:
            not recorded, images are used at their size, which must then be the same for all).
        language: whether the policy reads ``instruction`` (then it is required).
        depth_scale: metres per depth unit (0.001 for millimetres); None = depth already in metres.
    Returns:
        (batched observation: ``rgb (B, h, w, 3) uint8``, ``depth (B, h, w) float32`` m,
        ``intrinsic_cv (B, 3, 3)`` and ``extrinsic_cv (B, 3, 4)`` float32, ``proprio (B, 4)``
        float32, ``instruction`` list of B str; whether ``obs`` was batched).
    Raises:
        ObservationError: a key is missing or a value has the wrong type, shape, dtype or unit.
    """
    if not isinstance(obs, Mapping):
        raise ObservationError(f"observation: expected a mapping of keys to arrays, got {type(obs).__name__}")
    if depth_scale is not None and not (isinstance(depth_scale, (int, float)) and depth_scale > 0):
        raise ObservationError(f"depth_scale={depth_scale!r}: expected metres per depth unit > 0 (0.001 for mm)")
    first_key = keys.obs_key(cameras[0], keys.RGB)
    first = _array(obs, first_key, "(H, W, 3) uint8 RGB")
    batched = first.ndim == 4
    out: dict[str, Any] = {}
    b = first.shape[0] if batched else 1
    if b == 0:
        raise ObservationError(f"{first_key}: a batch of 0 observations; pass at least one")
    sizes = {}
    for cam in cameras:
        k_rgb, k_d = keys.obs_key(cam, keys.RGB), keys.obs_key(cam, keys.DEPTH)
        k_in, k_ex = keys.obs_key(cam, keys.INTRINSIC), keys.obs_key(cam, keys.EXTRINSIC)
        rgb = _array(obs, k_rgb, "(H, W, 3) uint8 RGB")
        _shape(k_rgb, rgb, (None, None, 3), batched, "(H, W, 3) uint8 RGB")
        if min(rgb.shape[-3:-1]) < 1:
            raise ObservationError(f"{k_rgb}: expected an image of at least 1 x 1 pixels, got {rgb.shape[-3:-1]}")
        if rgb.dtype != np.uint8:
            raise ObservationError(
                f"{k_rgb}: expected uint8 RGB in 0..255, got {rgb.dtype}; convert it, e.g. "
                "(rgb * 255).round().astype(np.uint8) for floats in [0, 1]"
            )
        depth = _array(obs, k_d, "(H, W) depth in metres")
        if depth.ndim == rgb.ndim and depth.shape[-1] == 1:  # (H, W, 1), as ManiSkill gives it
            depth = depth[..., 0]
        _shape(k_d, depth, (None, None), batched, "(H, W) depth")
        if depth.shape[-2:] != rgb.shape[-3:-1]:
            raise ObservationError(f"{k_d}: expected the size of {k_rgb} {rgb.shape[-3:-1]}, got {depth.shape[-2:]}")
        depth = _depth_metres(k_d, depth, depth_scale)
        intr = _array(obs, k_in, "(3, 3) OpenCV intrinsics")
        _shape(k_in, intr, (3, 3), batched, "(3, 3) OpenCV intrinsics")
        intr = intr.astype(np.float64).reshape(b, 3, 3)
        if not np.isfinite(intr).all() or (intr[:, 0, 0] <= 0).any() or (intr[:, 1, 1] <= 0).any():
            raise ObservationError(f"{k_in}: expected finite intrinsics with fx, fy > 0, got {intr[0].tolist()}")
        if not np.allclose(intr[:, 2], [0, 0, 1]):
            raise ObservationError(f"{k_in}: expected a last row [0, 0, 1], got {intr[0, 2].tolist()}")
        extr = _array(obs, k_ex, "(3, 4) or (4, 4) world -> camera extrinsics")
        if extr.ndim == (3 if batched else 2) and extr.shape[-2:] == (4, 4):
            last = extr.reshape(b, 4, 4)[:, 3]
            if not np.allclose(last, [0, 0, 0, 1], atol=1e-6):
                raise ObservationError(f"{k_ex}: expected a last row [0, 0, 0, 1] in a (4, 4) extrinsic, got {last[0]}")
            extr = extr[..., :3, :]
        _shape(k_ex, extr, (3, 4), batched, "(3, 4) or (4, 4) world -> camera extrinsics")
        extr = extr.astype(np.float64).reshape(b, 3, 4)
        rot = extr[:, :, :3]
        if not np.isfinite(extr).all() or not np.allclose(rot @ rot.transpose(0, 2, 1), np.eye(3), atol=1e-3):
            raise ObservationError(f"{k_ex}: expected a rotation [R | t] with R orthonormal, got {extr[0].tolist()}")
        rgb = rgb.reshape(b, *rgb.shape[-3:])
        depth = depth.reshape(b, *depth.shape[-2:])
        sizes[cam] = rgb.shape[1:3]
        if camera_size is not None and tuple(rgb.shape[1:3]) != tuple(camera_size):
            rgb, depth, intr = crop_and_resize(rgb, depth, intr, camera_size)
        out[k_rgb], out[k_d] = rgb, depth.astype(np.float32)
        out[k_in], out[k_ex] = intr.astype(np.float32), extr.astype(np.float32)
    if camera_size is None and len(set(sizes.values())) > 1:
        raise ObservationError(
            f"cameras of different sizes {sizes}: this checkpoint does not record its camera size; "
            "pass images of one size"
        )
    proprio = _array(obs, keys.PROPRIO, f"({keys.PROPRIO_DIM},) float proprioception")
    _shape(keys.PROPRIO, proprio, (keys.PROPRIO_DIM,), batched, f"({keys.PROPRIO_DIM},) float proprioception")
    if not np.issubdtype(proprio.dtype, np.number) or not np.isfinite(proprio.astype(np.float64)).all():
        raise ObservationError(f"{keys.PROPRIO}: expected finite numbers, got {proprio.tolist()}")
    out[keys.PROPRIO] = proprio.astype(np.float32).reshape(b, keys.PROPRIO_DIM)
    out[keys.INSTRUCTION] = _instructions(obs, batched, b, language)
    for key, v in out.items():
        if isinstance(v, np.ndarray) and v.shape[0] != b:
            raise ObservationError(f"{key}: expected a batch of {b} (as {first_key}), got {v.shape[0]}")
    return out, batched


def _depth_metres(key: str, depth: np.ndarray, scale: float | None) -> np.ndarray:
    if not (np.issubdtype(depth.dtype, np.floating) or np.issubdtype(depth.dtype, np.integer)):
        raise ObservationError(f"{key}: expected depth in metres (float), got {depth.dtype}")
    if np.issubdtype(depth.dtype, np.integer) and scale is None:
        raise ObservationError(
            f"{key}: expected depth in metres, got {depth.dtype} depth of unknown unit; pass depth_scale "
            "(metres per unit), e.g. depth_scale=0.001 for millimetres"
        )
    d = depth.astype(np.float32) * np.float32(scale if scale is not None else 1.0)
    d = np.where(np.isfinite(d), d, 0.0).astype(np.float32)
    if (d < 0).any():
        raise ObservationError(f"{key}: expected depth >= 0 (0 = no return), got a minimum of {float(d.min())}")
    if scale is None and d.size and float(d.max()) > MAX_DEPTH_M:
        raise ObservationError(
            f"{key}: depth up to {float(d.max()):.0f} is not metres (expected at most {MAX_DEPTH_M:.0f} m); "
            "pass depth_scale, e.g. depth_scale=0.001 for millimetres"
        )
    return d


def _instructions(obs: Mapping[str, Any], batched: bool, b: int, language: bool) -> list[str]:
    if keys.INSTRUCTION not in obs:
        if language:
            raise ObservationError(f"observation has no {keys.INSTRUCTION!r}: expected the task's instruction (str)")
        return [""] * b
    v = obs[keys.INSTRUCTION]
    if isinstance(v, str):
        out = [v] * b
    elif batched and isinstance(v, (list, tuple, np.ndarray)) and len(v) == b and all(isinstance(t, str) for t in v):
        out = list(v)
    else:
        want = f"a list of {b} str" if batched else "str"
        raise ObservationError(f"{keys.INSTRUCTION}: expected {want}, got {_describe(v)}")
    if language and any(not t.strip() for t in out):
        where = f" (sample {next(i for i, t in enumerate(out) if not t.strip())})" if batched else ""
        raise ObservationError(
            f"{keys.INSTRUCTION} is empty{where}: this policy reads the instruction; pass the task's, "
            "e.g. 'reach the red ball'"
        )
    return out


def crop_and_resize(
    rgb: np.ndarray, depth: np.ndarray, intrinsic: np.ndarray, size: tuple[int, int]
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Centre-crop to the aspect ratio of ``size`` = (h, w), resize by nearest neighbour, correct the intrinsics.

    Args:
        rgb: (B, H, W, 3). depth: (B, H, W). intrinsic: (B, 3, 3) OpenCV, pixel corners at integers.
    Returns:
        rgb (B, h, w, 3), depth (B, h, w), intrinsic (B, 3, 3) of the new image: output pixel j takes
        source pixel ``floor((j + 0.5) * W' / w)`` of the crop, and ``cx' = (cx - x0) * w / W'``,
        ``fx' = fx * w / W'`` (rows alike).
    """
    h, w = int(size[0]), int(size[1])
    src_h, src_w = rgb.shape[1:3]
    if src_w * h > src_h * w:  # wider than the target: crop the width
        crop_h, crop_w = src_h, max(1, round(src_h * w / h))
    else:
        crop_h, crop_w = max(1, round(src_w * h / w)), src_w
    y0, x0 = (src_h - crop_h) // 2, (src_w - crop_w) // 2
    rows = y0 + np.minimum(((np.arange(h) + 0.5) * crop_h / h).astype(np.int64), crop_h - 1)
    cols = x0 + np.minimum(((np.arange(w) + 0.5) * crop_w / w).astype(np.int64), crop_w - 1)
    sy, sx = h / crop_h, w / crop_w
    k = intrinsic.astype(np.float64).copy()
    k[:, 0, 0] *= sx
    k[:, 0, 1] *= sx
    k[:, 0, 2] = (k[:, 0, 2] - x0) * sx
    k[:, 1, 1] *= sy
    k[:, 1, 2] = (k[:, 1, 2] - y0) * sy
    return rgb[:, rows][:, :, cols], depth[:, rows][:, :, cols], k
