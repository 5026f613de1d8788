import math

import h5py
import numpy as np
import pytest
import torch
from sgr_testutils import small_cfg

from sgr.data import action as A
from sgr.data import keys
from sgr.data.augment import apply_se3, se3_perturbation
from sgr.data.caches import ensure_caches, point_cache_path
from sgr.data.dataset import SGRDataset, StepSampler, collate
from sgr.data.files import DatasetError, check_dataset_dir
from sgr.data.synthetic import SYNTHETIC_CAMERAS
from sgr.nn.encoders import build_encoder
from sgr.policies import get_method


def test_synthetic_dataset_follows_the_schema(synth_ds):
    with h5py.File(synth_ds / keys.SAMPLES_FILE, "r") as f:
        s = f[keys.ACTION_POS].shape[0]
        assert s == 10
        for cam in SYNTHETIC_CAMERAS:
            assert (
                f[keys.obs_key(cam, keys.RGB)].shape == (s, 64, 64, 3)
                and f[keys.obs_key(cam, keys.RGB)].dtype == np.uint8
            )
            assert (
                f[keys.obs_key(cam, keys.DEPTH)].shape == (s, 64, 64)
                and f[keys.obs_key(cam, keys.DEPTH)].dtype == np.float32
            )
            assert f[keys.obs_key(cam, keys.INTRINSIC)].shape == (s, 3, 3)
            assert f[keys.obs_key(cam, keys.EXTRINSIC)].shape == (s, 3, 4)
        assert f[keys.PROPRIO].shape == (s, 4) and f[keys.PROPRIO].dtype == np.float32
        assert f[keys.ACTION_QUAT].shape == (s, 4) and f[keys.ACTION_ROT_BINS].dtype == np.int64
        for k in (keys.ACTION_OPEN, keys.ACTION_IGNORE_COLLISIONS, keys.EPISODE_ID, keys.SEED, keys.STEP):
            assert f[k].shape == (s,) and f[k].dtype == np.int64
        assert f[keys.INSTRUCTION][0].decode().startswith("reach the")
        assert list(f.attrs[keys.ATTR_CAMERAS]) == list(SYNTHETIC_CAMERAS)
        assert (A.quat_to_bins(f[keys.ACTION_QUAT][()].astype(np.float64)) == f[keys.ACTION_ROT_BINS][()]).all()
    assert (synth_ds / keys.META_FILE).is_file()


def test_missing_dataset_errors(tmp_path):
    with pytest.raises(DatasetError, match="does not exist"):
        check_dataset_dir(tmp_path / "nope")
    (tmp_path / "empty").mkdir()
    with pytest.raises(DatasetError, match="samples.h5"):
        check_dataset_dir(tmp_path / "empty")


def test_point_cache_is_shared_by_networks_with_the_same_subsampling_plan(synth_ds):
    from sgr.config import RunConfig

    def path(method, **pointnet):
        cfg = small_cfg()
        cfg.model.set_method(method, cfg.train.preset)
        for k, v in pointnet.items():
            setattr(cfg.model.point_net(), k, v)
        return point_cache_path(synth_ds, RunConfig.from_dict(cfg.to_dict()))

    # pointnext-lfs ends in a global stage that sgrv2 has not; their subsampling stages are the same
    from sgr.config import preset

    assert (
        preset("smoke", "pointnext-lfs").model.point_net().strides[:-1]
        == preset("smoke", "sgrv2").model.point_net().strides
    )
    assert path("pointnext-lfs") == path("sgrv2")
    assert path("sgrv2", width=64) == path("sgrv2")  # the plan does not depend on the channels
    assert path("sgrv2", radius=0.2) != path("sgrv2")
    assert path("sgrv2", nsample=16) != path("sgrv2")
    assert path("sgrv2", strides=(1, 4, 2, 2, 2)) != path("sgrv2")


def test_caches_items_and_augmentation(synth_ds):
    cfg = small_cfg()
    spec = get_method("sgr")
    caches = ensure_caches([synth_ds], cfg, spec, lambda: build_encoder("random", 64))
    assert caches[0]["points"].exists() and caches[0]["features"].exists()
    assert point_cache_path(synth_ds, small_cfg(num_points=128)) != caches[0]["points"]
    ds = SGRDataset([synth_ds], caches, cfg, spec, training=False)
    item = ds[(0, 0)]
    n = cfg.data.num_points
    assert item[keys.B_POINTS].shape == (n, 3) and item[keys.B_PIXELS].shape == (n, 3)
    assert item[keys.B_IMAGE_FEATS].shape == (4, 32, 8, 8)
    assert item[keys.B_COLORS].min() >= -1 and item[keys.B_COLORS].max() <= 1
    # cached points are the back-projections of their pixels and lie in the workspace
    with h5py.File(synth_ds / keys.SAMPLES_FILE, "r") as f:
        from sgr.data import pointcloud

        pix = item[keys.B_PIXELS]
        cams = cfg.data.cameras
        d = torch.from_numpy(np.stack([f[keys.obs_key(c, keys.DEPTH)][0] for c in cams]))
        k = torch.from_numpy(np.stack([f[keys.obs_key(c, keys.INTRINSIC)][0] for c in cams]))
        e = torch.from_numpy(np.stack([f[keys.obs_key(c, keys.EXTRINSIC)][0] for c in cams]))
        pts = pointcloud.backproject(d, k, e)[pix[:, 0], pix[:, 1], pix[:, 2]]
        assert torch.allclose(pts, item[keys.B_POINTS], atol=1e-5)
        assert pointcloud.crop_mask(pts, cfg.model.bounds).all()
    # training items: the SE(3) perturbation moves points and action together (rigidly)
    cfg_rigid = small_cfg()
    cfg_rigid.augment.resample = False
    cfg_rigid.augment.color_drop = 0.0
    tr = SGRDataset([synth_ds], caches, cfg_rigid, spec, training=True)
    a, b = ds[(3, 5)], tr[(3, 5)]
    assert not torch.allclose(a[keys.B_POINTS], b[keys.B_POINTS])
    da = torch.cdist(a[keys.B_ACT_POS][None], a[keys.B_POINTS])[0]
    db = torch.cdist(b[keys.B_ACT_POS][None], b[keys.B_POINTS])[0]
    assert (da - db).abs().max() < 1e-4
    # ... and the named object's position (the grounding label) with them
    assert torch.allclose(a[keys.B_GROUND_POS], torch.from_numpy(ds.meta[0][keys.GROUND_POS][3]))
    ga = torch.cdist(a[keys.B_GROUND_POS][None], a[keys.B_POINTS])[0]
    gb = torch.cdist(b[keys.B_GROUND_POS][None], b[keys.B_POINTS])[0]
    assert (ga - gb).abs().max() < 1e-4
    for k in (keys.nbr_key(1), keys.fps_key(2)):
        assert torch.equal(a[k], b[k])  # the plan stays valid
    # resampling and colour drop draw other subsets / zero colours
    cfg_aug = small_cfg()
    cfg_aug.augment.color_drop = 1.0
    c = SGRDataset([synth_ds], caches, cfg_aug, spec, training=True)[(3, 5)]
    assert (c[keys.B_COLORS] == 0).all()
    tr = SGRDataset([synth_ds], caches, cfg, spec, training=True)
    batch = collate([tr[(i, i)] for i in range(4)])
    assert batch[keys.B_POINTS].shape == (4, n, 3) and len(batch[keys.B_INSTRUCTION]) == 4
    assert batch[keys.B_IMAGE_HW] == (64, 64)


def test_apply_se3_is_rigid_and_moves_the_action():
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(50, 3)).astype(np.float32)
    pos = pts[7].copy()
    quat = A.euler_to_quat(np.array([math.pi, 0.0, 0.3]))
    shift, yaw = se3_perturbation(rng, 0.125, 45)
    assert np.abs(shift).max() <= 0.125 and abs(yaw) <= math.radians(45)
    p2, pos2, q2 = apply_se3(pts, pos, quat, shift, yaw, np.zeros(3))
    assert np.allclose(np.linalg.norm(p2[1:] - p2[:-1], axis=1), np.linalg.norm(pts[1:] - pts[:-1], axis=1), atol=1e-5)
    assert np.allclose(p2[7], pos2, atol=1e-5)
    e2 = A.quat_to_euler(q2.astype(np.float64))
    assert abs(A.wrap_angle(e2[2] - (0.3 + yaw))) < 1e-5


def test_step_sampler_is_a_function_of_step():
    s = StepSampler([10, 90], 8, seed=3, start_step=0, total_steps=50)
    again = StepSampler([10, 90], 8, seed=3, start_step=20, total_steps=50)
    assert list(s)[20:] == list(again)
    tasks = np.array([g >= 10 for st in range(50) for g, _ in s.batch(st)])
    assert 0.35 < tasks.mean() < 0.65  # task-balanced despite 10 vs 90 samples
    assert StepSampler([5], 4, 0, 0, 3, rank=1).batch(0) != StepSampler([5], 4, 0, 0, 3, rank=0).batch(0)


@pytest.mark.parametrize("method", ["sgr", "sgrv2", "pointnext-lfs"])
def test_dataset_and_predict_action_give_identical_network_inputs(synth_ds, method):
    """One observation -> points function: the cached training sample and the raw observation
    through ``predict_action``'s path reach the network as the same tensors."""
    import h5py
    from sgr_testutils import small_cfg

    from sgr.data import keys as K
    from sgr.data.caches import ensure_caches
    from sgr.data.dataset import SGRDataset, collate
    from sgr.nn.encoders import build_encoder
    from sgr.policies import build_policy, get_method

    cfg = small_cfg()
    cfg.model.set_method(method, cfg.train.preset)
    cfg.model.language = True
    cfg.model.bounds = (-0.6, -0.45, 0.01, 0.25, 0.45, 0.6)  # a task box that cuts the table
    cfg.data.datasets = (str(synth_ds),)
    spec = get_method(method)
    caches = ensure_caches(cfg.data.datasets, cfg, spec, lambda: build_encoder("random", 64))
    ds = SGRDataset(cfg.data.datasets, caches, cfg, spec, training=False)
    train_batch = collate([ds[(0, 0)]])
    pol = build_policy(cfg).eval()
    with h5py.File(synth_ds / K.SAMPLES_FILE, "r") as f:
        obs = {K.obs_key(c, fld): f[K.obs_key(c, fld)][0] for c in cfg.data.cameras for fld in K.CAMERA_FIELDS}
        obs[K.PROPRIO] = f[K.PROPRIO][0]
        obs[K.INSTRUCTION] = f[K.INSTRUCTION][0].decode()
    obs_batch, _ = pol.prepare_observation(obs)
    for k in [K.B_POINTS, K.B_COLORS, K.B_PIXELS, K.B_PROPRIO] + [
        k for k in train_batch if k.startswith(("fps_", "nbr_"))
    ]:
        assert torch.equal(train_batch[k].to(obs_batch[k].dtype), obs_batch[k]), k
    z = train_batch[K.B_POINTS][0, :, 2]
    assert (z >= 0.01).all(), "points below the box floor (the table) must be cropped"
    with torch.no_grad():
        a, b = pol.network_inputs(train_batch), pol.network_inputs(obs_batch)
    for k in ("p", "f", "pixels", "text"):
        assert torch.allclose(a[k], b[k], atol=1e-6), k
    if a["image_feats"] is not None:
        assert torch.allclose(a["image_feats"], b["image_feats"], atol=2e-2)  # the cache stores float16


def test_the_loaders_neighbour_order_is_transpose_order_exactly():
    import numpy as np
    import torch

    from sgr.data.dataset import neighbour_order
    from sgr.nn.grouped_mlp import transpose_order

    rng = np.random.default_rng(0)
    for dtype, n in ((np.int16, 1024), (np.int32, 70_000)):
        nbr = rng.integers(0, n, (256, 32)).astype(dtype)
        nbr[:, -4:] = nbr[:, :1]  # ball query's padding: repeated indices, where stability matters
        want = transpose_order(torch.from_numpy(nbr.astype(np.int64))[None])[0]
        got = neighbour_order(nbr)
        assert got.dtype == torch.int64 and torch.equal(got, want)
