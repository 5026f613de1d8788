import math

import numpy as np
import pytest
import torch

from sgr.data import action as A
from sgr.data import keys


def _random_quats(n, seed=0):
    rng = np.random.default_rng(seed)
    q = rng.normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def test_quat_euler_matches_scipy_extrinsic_xyz():
    from scipy.spatial.transform import Rotation

    q = _random_quats(500)
    e = A.quat_to_euler(q)
    ref = Rotation.from_quat(q[:, [1, 2, 3, 0]]).as_euler("xyz")
    assert np.abs(A.wrap_angle(e - ref)).max() < 1e-9
    assert np.abs(A.quat_to_matrix(q) - Rotation.from_quat(q[:, [1, 2, 3, 0]]).as_matrix()).max() < 1e-12


def test_quat_euler_quat_round_trip():
    q = _random_quats(2000, 1)
    q2 = A.euler_to_quat(A.quat_to_euler(q))
    assert np.degrees(A.quat_angle_between(q, q2)).max() < 1e-4


def test_bins_round_trip_within_half_a_bin():
    q = _random_quats(5000, 2)
    e = A.quat_to_euler(q)
    bins = A.quat_to_bins(q)
    assert bins.dtype == np.int64 and bins.min() >= 0 and bins.max() < keys.ROT_BINS
    e2 = A.bins_to_euler(bins)
    err = np.degrees(np.abs(A.wrap_angle(e2 - e)))
    assert err.max() <= keys.ROT_RESOLUTION_DEG / 2 + 1e-6  # 2.5 degrees per angle
    # the decoded orientation is within the three per-axis errors combined
    assert np.degrees(A.quat_angle_between(q, A.bins_to_quat(bins))).max() <= 3 * 2.5 + 1e-6


def test_bins_are_stable_under_decode_encode():
    rng = np.random.default_rng(3)
    bins = np.stack([rng.integers(0, 72, 500), rng.integers(19, 54, 500), rng.integers(0, 72, 500)], -1)
    assert (A.quat_to_bins(A.bins_to_quat(bins)) == bins).all()


def test_bin_centres():
    c = A.bin_centres(deg=True)
    assert c.shape == (72,) and c[0] == -180 and c[36] == 0 and c[1] - c[0] == 5


def test_types_follow_input():
    q = torch.tensor([[1.0, 0, 0, 0]])
    assert isinstance(A.quat_to_bins(q), torch.Tensor)
    assert isinstance(A.quat_to_bins(q.numpy()), np.ndarray)
    assert A.quat_to_bins(q).tolist() == [[36, 36, 36]]


def test_encode_decode_action_dict():
    q = _random_quats(4, 4)
    pos = np.random.default_rng(0).normal(size=(4, 3))
    enc = A.encode_action(pos, q, [1, 0, 1, 0], [0, 0, 1, 1])
    assert set(enc) == set(keys.ACTION_KEYS)
    assert enc[keys.ACTION_POS].dtype == np.float32 and enc[keys.ACTION_ROT_BINS].shape == (4, 3)
    assert enc[keys.ACTION_OPEN].tolist() == [1, 0, 1, 0]
    dec = A.decode_action(
        enc[keys.ACTION_POS],
        enc[keys.ACTION_ROT_BINS],
        enc[keys.ACTION_OPEN],
        enc[keys.ACTION_IGNORE_COLLISIONS],
    )
    assert np.degrees(A.quat_angle_between(dec.quat, q)).max() <= 7.5 + 1e-6
    assert (dec.rot_bins == enc[keys.ACTION_ROT_BINS]).all()


def test_decode_logits():
    rot = torch.zeros(2, 3, 72)
    rot[:, 0, 10] = rot[:, 1, 36] = rot[:, 2, 71] = 5
    a = A.decode_logits(torch.zeros(2, 3), rot, torch.tensor([[0.0, 1], [1, 0]]), torch.tensor([[1.0, 0], [0, 1]]))
    assert a.open.tolist() == [1, 0] and a.ignore_collisions.tolist() == [0, 1]
    assert a.rot_bins.tolist() == [[10, 36, 71]] * 2
    with pytest.raises(ValueError):
        A.decode_logits(torch.zeros(1, 3), torch.zeros(1, 3, 10), torch.zeros(1, 2), torch.zeros(1, 2))


def test_rotate_action_yaw_composes():
    pos = torch.tensor([[1.0, 0.0, 0.5]])
    quat = torch.tensor([[1.0, 0.0, 0.0, 0.0]])
    p2, q2 = A.rotate_action_yaw(pos, quat, torch.tensor([math.pi / 2]), torch.zeros(3), torch.zeros(1, 3))
    assert torch.allclose(p2, torch.tensor([[0.0, 1.0, 0.5]]), atol=1e-6)
    assert torch.allclose(A.quat_to_euler(q2), torch.tensor([[0.0, 0.0, math.pi / 2]]), atol=1e-6)


def test_normalized_timestep():
    assert keys.normalized_timestep(0, 5) == 1.0
    assert keys.normalized_timestep(4, 5) == -1.0
    assert keys.normalized_timestep(2, 5) == 0.0
    with pytest.raises(ValueError):
        keys.normalized_timestep(0, 1)
    with pytest.raises(ValueError):
        keys.normalized_timestep(5, 5)
