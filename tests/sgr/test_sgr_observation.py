"""The observation contract of predict_action (sgr/data/observation.py): checked keys, dtypes and units,
any image size cropped and resized with its intrinsics corrected (paper, Appendix D)."""

import numpy as np
import pytest
import torch
from sgr_testutils import small_cfg

from sgr.data import keys, pointcloud
from sgr.data.observation import ObservationError, conform_observation, crop_and_resize
from sgr.data.synthetic import SYNTHETIC_CAMERAS, _look_at, _render
from sgr.nn.encoders import build_encoder
from sgr.policies import build_policy

CAMS = SYNTHETIC_CAMERAS
EYES = [np.array([0.7, 0.0, 0.75]), np.array([0.1, 0.7, 0.8]), np.array([0.1, -0.7, 0.8]), np.array([-0.1, 0.05, 0.5])]
K64 = np.array([[57.6, 0, 32], [0, 57.6, 32], [0, 0, 1]])


def _k(h, w):
    """Intrinsics of an (h, w) image whose centre square, resized to 64 x 64, is the K64 camera."""
    s = min(h, w) / 64
    return np.array(
        [[57.6 * s, 0, 32 * s + (w - min(h, w)) / 2], [0, 57.6 * s, 32 * s + (h - min(h, w)) / 2], [0, 0, 1]]
    )


def _obs(h, w, k=None):
    """A table seen by the four cameras at (h, w), as a caller would pass it."""
    obs = {}
    rng = np.random.default_rng(0)
    for cam, eye in zip(CAMS, EYES):
        ext = _look_at(eye, np.array([-0.1, 0.0, 0.0]))
        intr = _k(h, w) if k is None else k
        rgb, depth = _render(eye, ext, intr, h, w, [], 0.0, rng)
        obs[keys.obs_key(cam, keys.RGB)] = rgb
        obs[keys.obs_key(cam, keys.DEPTH)] = depth
        obs[keys.obs_key(cam, keys.INTRINSIC)] = intr.astype(np.float32)
        obs[keys.obs_key(cam, keys.EXTRINSIC)] = ext.astype(np.float32)
    obs[keys.PROPRIO] = np.array([1.0, 0.04, 0.04, 1.0], np.float32)
    obs[keys.INSTRUCTION] = "reach the red ball"
    return obs


def _conform(obs, size=(64, 64), **kw):
    return conform_observation(obs, CAMS, size, language=True, **kw)


FRONT = keys.obs_key(CAMS[0], keys.RGB)
DEPTH = keys.obs_key(CAMS[0], keys.DEPTH)
INTR = keys.obs_key(CAMS[0], keys.INTRINSIC)
EXTR = keys.obs_key(CAMS[0], keys.EXTRINSIC)


def _set(key, fn):
    return lambda o: o.__setitem__(key, fn(o[key]))


MISMATCHES = [
    ("missing depth", lambda o: o.pop(DEPTH), DEPTH, f"no '{DEPTH}'"),
    ("float rgb", _set(FRONT, lambda v: v.astype(np.float32) / 255), FRONT, "uint8"),
    ("channels first", _set(FRONT, lambda v: v.transpose(2, 0, 1).copy()), FRONT, "(H, W, 3)"),
    ("rgba", _set(FRONT, lambda v: np.concatenate([v, v[..., :1]], -1)), FRONT, "(H, W, 3)"),
    ("uint16 mm without scale", _set(DEPTH, lambda v: (v * 1000).astype(np.uint16)), DEPTH, "depth_scale=0.001"),
    ("float mm without scale", _set(DEPTH, lambda v: v * 1000), DEPTH, "depth_scale"),
    ("negative depth", _set(DEPTH, lambda v: v - 5), DEPTH, ">= 0"),
    ("depth of another size", _set(DEPTH, lambda v: v[:-1]), DEPTH, "size of"),
    ("intrinsics 2x2", _set(INTR, lambda v: v[:2, :2]), INTR, "(3, 3)"),
    ("extrinsic bad 4x4", _set(EXTR, lambda v: np.concatenate([v, [[0, 0, 1, 1]]])), EXTR, "[0, 0, 0, 1]"),
    ("extrinsic not a rotation", _set(EXTR, lambda v: v * 2), EXTR, "orthonormal"),
    ("proprio (3,)", _set(keys.PROPRIO, lambda v: v[:3]), keys.PROPRIO, "(4,)"),
    ("instruction not str", _set(keys.INSTRUCTION, lambda v: 3), keys.INSTRUCTION, "str"),
    ("no instruction", lambda o: o.pop(keys.INSTRUCTION), keys.INSTRUCTION, "instruction"),
]


@pytest.mark.parametrize("name,mutate,key,needle", MISMATCHES, ids=[m[0] for m in MISMATCHES])
def test_each_mismatch_is_one_error_naming_the_key(name, mutate, key, needle):
    obs = _obs(64, 64)
    mutate(obs)
    with pytest.raises(ValueError) as e:
        _conform(obs)
    msg = str(e.value)
    assert isinstance(e.value, ObservationError) and "\n" not in msg
    assert key in msg and "expected" in msg and needle in msg, msg


def test_units_and_layouts_that_are_converted():
    obs = _obs(64, 64)
    ref, batched = _conform(obs)
    assert not batched and ref[DEPTH].dtype == np.float32 and ref[EXTR].shape == (1, 3, 4)
    mm = dict(obs, **{DEPTH: np.round(obs[DEPTH] * 1000).astype(np.uint16)})
    out, _ = _conform(mm, depth_scale=0.001)
    assert np.allclose(out[DEPTH], ref[DEPTH], atol=6e-4)
    four = dict(obs, **{EXTR: np.concatenate([obs[EXTR], [[0, 0, 0, 1]]]).astype(np.float32)})
    out, _ = _conform(four)
    assert np.array_equal(out[EXTR], ref[EXTR])
    batch = {k: (np.stack([v, v]) if not isinstance(v, str) else [v, "open the door"]) for k, v in obs.items()}
    out, batched = _conform(batch)
    assert (
        batched
        and out[FRONT].shape == (2, 64, 64, 3)
        and out[keys.INSTRUCTION] == [obs[keys.INSTRUCTION], "open the door"]
    )
    with pytest.raises(ObservationError, match="depth_scale=-1"):
        _conform(obs, depth_scale=-1)


def test_crop_and_resize_gives_the_trained_camera_exactly():
    """448 x 576 frames whose centre square is 7x the K64 camera: the conformed images and intrinsics are
    those of a 64 x 64 rendering with K64 (odd integer scale: nearest neighbour hits pixel centres)."""
    big, _ = _conform(_obs(448, 576))
    small, _ = _conform(_obs(64, 64, K64))
    for cam in CAMS:
        for f in (keys.RGB, keys.DEPTH):
            assert np.array_equal(big[keys.obs_key(cam, f)], small[keys.obs_key(cam, f)]), (cam, f)
        assert np.allclose(big[keys.obs_key(cam, keys.INTRINSIC)], K64, atol=1e-4)


@pytest.mark.parametrize("hw", [(480, 640), (720, 1280), (100, 60)])
def test_any_size_back_projects_onto_the_points_of_the_trained_camera(hw):
    """Per pixel, the conformed frame back-projects where the 64 x 64 K64 camera's own pixel does (up to
    the half source pixel nearest neighbour moves); without the crop correction it does not."""
    h, w = hw
    out, _ = _conform(_obs(h, w))
    ref, _ = _conform(_obs(64, 64, K64))
    for cam in CAMS:
        d, e = (torch.from_numpy(out[keys.obs_key(cam, f)]) for f in (keys.DEPTH, keys.EXTRINSIC))
        k = torch.from_numpy(out[keys.obs_key(cam, keys.INTRINSIC)])
        assert d.shape == (1, 64, 64) and torch.allclose(k[0].double(), torch.from_numpy(K64), atol=1e-3)
        d_ref = torch.from_numpy(ref[keys.obs_key(cam, keys.DEPTH)])
        valid = (d > 0) & (d_ref > 0)
        assert valid.sum() > 1000
        p_ref = pointcloud.backproject(d_ref, torch.from_numpy(K64)[None], e)[valid]
        err = (pointcloud.backproject(d, k, e)[valid] - p_ref).norm(dim=-1)
        one_source_pixel = d_ref[valid].median() / (57.6 * min(h, w) / 64)  # metres a source pixel spans
        assert err.median() < one_source_pixel, (cam, float(err.median()))
        uncorrected = k.clone()
        uncorrected[:, :2, 2] = torch.tensor(_k(h, w)[:2, 2]) * 64 / min(h, w)  # scaled, crop offset forgotten
        bad = (pointcloud.backproject(d, uncorrected, e)[valid] - p_ref).norm(dim=-1)
        assert bad.median() > 10 * err.median() + 0.01, (cam, float(bad.median()))


def test_crop_and_resize_corrects_skew_and_rows():
    rgb = np.zeros((1, 30, 10, 3), np.uint8)
    k = np.array([[[10.0, 1.0, 5.0], [0, 10.0, 15.0], [0, 0, 1]]])
    _, d, k2 = crop_and_resize(rgb, np.zeros((1, 30, 10)), k, (5, 5))
    assert d.shape == (1, 5, 5) and np.allclose(k2[0], [[5, 0.5, 2.5], [0, 5, 2.5], [0, 0, 1]])


def test_predict_action_takes_any_size_and_refuses_a_bad_observation():
    cfg = small_cfg()
    cfg.data.camera_size = (64, 64)
    cfg.model.encoder_fingerprint = build_encoder("random", 64).fingerprint()
    pol = build_policy(cfg)
    a = pol.predict_action(_obs(64, 64, K64))
    b = pol.predict_action(_obs(448, 576))
    assert np.allclose(a.pos, b.pos, atol=1e-5) and np.allclose(a.quat, b.quat, atol=1e-5)
    c = pol.predict_action(_obs(480, 640))
    assert c.pos.shape == (3,)
    obs = _obs(64, 64, K64)
    obs[DEPTH] = np.round(obs[DEPTH] * 1000).astype(np.uint16)
    with pytest.raises(ValueError, match="depth_scale"):
        pol.predict_action(obs)
    assert pol.predict_action(obs, depth_scale=0.001).pos.shape == (3,)
