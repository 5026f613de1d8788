"""ManiSkill's int16 millimetre depth read as ManiSkill means it: wrapped, saturated, zero and
past-the-far-plane values are "no return" (0), never a negative or a far surface."""

import numpy as np
import torch

from demos.observations import camera_arrays, depth_metres
from sgr.data.observation import conform_observation


def test_wrapped_saturated_and_far_depth_is_no_return():
    raw = np.array([[-32768, -5, 0, 500], [32767, 12000, 1, 9000]], np.int16)
    d = depth_metres(raw, far=10.0)
    assert d.dtype == np.float32
    np.testing.assert_allclose(d, [[0, 0, 0, 0.5], [0, 0, 0.001, 9.0]])
    assert depth_metres(raw)[1, 1] == 12.0  # no far plane given: only the int16 extremes drop
    f = depth_metres(np.array([np.nan, -np.inf, np.inf, -1.0, 2.5], np.float32))
    np.testing.assert_allclose(f, [0, 0, 0, 0, 2.5])


def _obs(depth_mm: np.ndarray) -> dict:
    h, w = depth_mm.shape
    cam = {"rgb": torch.zeros(1, h, w, 3, dtype=torch.uint8), "depth": torch.from_numpy(depth_mm)[None, ..., None]}
    param = {
        "intrinsic_cv": torch.tensor([[[20.0, 0, w / 2], [0, 20.0, h / 2], [0, 0, 1]]]),
        "extrinsic_cv": torch.eye(4)[None, :3],
    }
    return {"sensor_data": {"hand_camera": cam}, "sensor_param": {"hand_camera": param}}


def test_a_view_of_nothing_reaches_the_policy_as_no_return():
    """The observation that failed every smoke-protocol episode (``hand_camera/depth: expected depth
    >= 0 ..., got a minimum of -32.768``) now passes the policy's contract with those pixels empty."""
    depth = np.full((8, 8), -32768, np.int16)
    depth[:4] = 800
    arrays = camera_arrays(_obs(depth), ("hand_camera",), far={"hand_camera": 100.0})["hand_camera"]
    assert arrays["depth"].min() == 0.0 and (arrays["depth"] > 0).sum() == 32
    obs = {f"obs/hand_camera/{k}": v for k, v in arrays.items()}
    obs["proprio"], obs["instruction"] = np.zeros(4, np.float32), "reach the cube"
    out, _ = conform_observation(obs, ("hand_camera",), (8, 8), language=True)
    assert out["obs/hand_camera/depth"].min() == 0.0
