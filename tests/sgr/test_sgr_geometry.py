import numpy as np
import pytest
import torch

from sgr.data import pointcloud


def _camera(seed=0):
    g = torch.Generator().manual_seed(seed)
    k = torch.tensor([[70.0, 0.0, 32.0], [0.0, 72.0, 30.0], [0.0, 0.0, 1.0]])
    ang = torch.rand(3, generator=g)
    from sgr.data.action import euler_to_matrix

    rot = euler_to_matrix(ang.double()).float()
    t = torch.randn(3, generator=g)
    return k, torch.cat([rot, t[:, None]], 1)


def test_backproject_shapes_and_inverse_of_projection():
    b, h, w = 2, 40, 64
    ks, es = zip(*[_camera(i) for i in range(b)])
    k, e = torch.stack(ks), torch.stack(es)
    depth = 0.5 + torch.rand(b, h, w)
    pts = pointcloud.backproject(depth, k, e)
    assert pts.shape == (b, h, w, 3)
    rc = pointcloud.project(pts.reshape(b, -1, 3), k, e)
    rows, cols = torch.meshgrid(torch.arange(h) + 0.5, torch.arange(w) + 0.5, indexing="ij")
    assert torch.allclose(rc[..., 0].reshape(b, h, w), rows.expand(b, h, w), atol=1e-3)
    assert torch.allclose(rc[..., 1].reshape(b, h, w), cols.expand(b, h, w), atol=1e-3)
    assert torch.allclose(rc[..., 2].reshape(b, h, w), depth, atol=1e-5)


def test_backproject_rejects_bad_shape():
    with pytest.raises(ValueError):
        pointcloud.backproject(torch.ones(4, 4), torch.eye(3)[None], torch.zeros(1, 3, 4))


def test_crop_and_resampling_keep_source_pixels():
    k, e = _camera(1)
    depth = (1.0 + torch.rand(3, 24, 32)).float()
    depth[0, :4] = 0  # no return
    pts, pix, valid = pointcloud.multiview_points(depth, k.expand(3, 3, 3), e.expand(3, 3, 4))
    assert pts.shape == (3 * 24 * 32, 3) and pix.shape == pts.shape and not valid[: 4 * 32].any()
    bounds = torch.cat([pts[valid].min(0).values + 0.1, pts[valid].max(0).values - 0.1]).tolist()
    sel = pointcloud.sample_point_indices(
        pts, valid, 200, bounds, num_draws=3, generator=torch.Generator().manual_seed(0)
    )
    assert sel.shape == (3, 200)
    assert not torch.equal(sel[0], sel[1])  # resampling differs between draws
    chosen = pts[sel]
    assert pointcloud.crop_mask(chosen, bounds).all() and valid[sel].all()
    # every point is the back-projection of its pixel
    p = pix[sel[0]]
    again = pointcloud.backproject(depth, k.expand(3, 3, 3), e.expand(3, 3, 4))[p[:, 0], p[:, 1], p[:, 2]]
    assert torch.allclose(again, chosen[0])
    assert torch.equal(pointcloud.flat_pixel_index(p, 24, 32), sel[0])


def test_sampling_small_and_empty_clouds():
    pts = torch.rand(50, 3)
    valid = torch.ones(50, dtype=torch.bool)
    sel = pointcloud.sample_point_indices(pts, valid, 80, (0, 0, 0, 1, 1, 1), num_draws=1)
    assert sel.shape == (1, 80) and set(range(50)) <= set(sel[0].tolist())
    sel = pointcloud.sample_point_indices(pts, valid, 10, (5, 5, 5, 6, 6, 6), num_draws=1)  # nothing inside
    assert sel.shape == (1, 10)


def test_bounds_centre_scale_isotropic():
    c, s = pointcloud.bounds_centre_scale((-1, 0, 0, 1, 4, 1))
    assert torch.allclose(c, torch.tensor([0.0, 2.0, 0.5])) and s == 2.0


@pytest.mark.render
def test_backprojection_matches_maniskill_pointcloud():
    """Our back-projection of ManiSkill's depth equals ManiSkill's own point cloud.

    (1) Sub-millimetre: the float "Position" texture of the same render, turned into a
    point cloud by ManiSkill's ``sensor_data_to_pointcloud`` path (cam2world_gl),
    against ``backproject`` of its depth with ``intrinsic_cv``/``extrinsic_cv``.
    (2) The stock ``obs_mode="pointcloud"`` observation against ``backproject`` of the
    stock ``rgb+depth+segmentation`` depth of the same seed: both are quantised to
    integer millimetres by ManiSkill, so the bound is the quantisation (< 2 mm, mean < 1 mm).
    """
    gym = pytest.importorskip("gymnasium")
    import mani_skill.envs  # noqa: F401

    # (1) float positions need the "default" shader pack (the stock "minimal" one stores int16 mm)
    env = gym.make("PickCube-v1", obs_mode="rgb+depth+segmentation", sensor_configs=dict(shader_pack="default"))
    try:
        obs, _ = env.reset(seed=0)
        cam = env.unwrapped.scene.sensors["base_camera"]
        raw = cam.get_obs(rgb=False, depth=False, position=True, segmentation=False, apply_texture_transforms=False)
        position = raw["Position"][0].float()  # (H, W, 4) OpenGL camera frame (x right, y up, -z forward), metres
        params = obs["sensor_param"]["base_camera"]
        intr, extr = params["intrinsic_cv"].float(), params["extrinsic_cv"].float()
        cam2world = params["cam2world_gl"][0].float()
        depth = -position[..., 2]
        hit = depth < 5.0  # the far plane is at 10 m; the scene is within 2 m
        depth = torch.where(hit, depth, torch.zeros_like(depth))
        ours = pointcloud.backproject(depth[None], intr, extr)[0]
        # ManiSkill's sensor_data_to_pointcloud: [x, y, z, 1] @ cam2world_gl^T
        pos_h = torch.cat([position[..., :3], torch.ones_like(position[..., :1])], -1)
        theirs = (pos_h.reshape(-1, 4) @ cam2world.T)[:, :3].reshape(ours.shape)
        err = (ours - theirs)[hit].norm(dim=-1)
        assert hit.sum() > 1000
        assert err.max().item() < 1e-4, err.max()
    finally:
        env.close()
    # (2) the stock observation modes of the same seed
    env = gym.make("PickCube-v1", obs_mode="rgb+depth+segmentation")
    try:
        obs, _ = env.reset(seed=0)
        params = obs["sensor_param"]["base_camera"]
        intr, extr = params["intrinsic_cv"].float(), params["extrinsic_cv"].float()
        depth_mm = obs["sensor_data"]["base_camera"]["depth"][0, ..., 0].float() / 1000.0
        ours_q = pointcloud.backproject(depth_mm[None], intr, extr)[0].reshape(-1, 3)
    finally:
        env.close()
    env_pc = gym.make("PickCube-v1", obs_mode="pointcloud")
    try:
        obs_pc, _ = env_pc.reset(seed=0)
        xyzw = obs_pc["pointcloud"]["xyzw"][0]
    finally:
        env_pc.close()
    valid = (xyzw[:, 3] > 0) & (depth_mm.reshape(-1) > 0)
    err_q = (ours_q - xyzw[:, :3])[valid].norm(dim=-1)
    assert valid.sum() > 1000
    assert err_q.mean().item() < 1e-3 and err_q.max().item() < 2e-3
    assert np.isfinite(err_q.numpy()).all()
