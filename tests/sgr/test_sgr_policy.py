import h5py
import numpy as np
import pytest
import torch
from sgr_testutils import small_cfg

from sgr.data import keys
from sgr.data.action import KeyframeAction
from sgr.data.synthetic import synthetic_batch
from sgr.nn.encoders import build_encoder
from sgr.policies import build_policy, get_method, method_names
from sgr.policies.base import HEAD_DIM
from sgr.policies.sgr.modeling_sgr import SGRPolicy


def _batch(cfg, b=3, seed=0):
    return synthetic_batch(cfg, get_method(cfg.model.method), b, seed=seed, image_hw=(64, 64))


@pytest.mark.parametrize("language", [False, True])
def test_shapes_through_every_stage(language):
    cfg = small_cfg()
    cfg.model.language = language
    pol = build_policy(cfg)
    assert isinstance(pol, SGRPolicy)
    batch = _batch(cfg)
    seen = {}
    enc = pol.fusion.encoder
    hooks = [enc.stem.register_forward_hook(lambda m, i, o: seen.__setitem__("stem", tuple(o.shape)))]
    for i, st in enumerate(enc.stages, 1):
        hooks.append(
            st.register_forward_hook(
                lambda m, inp, o, i=i: seen.__setitem__(i, tuple((o[1] if isinstance(o, tuple) else o).shape))
            )
        )
    hooks.append(pol.fusion.semantic.register_forward_hook(lambda m, i, o: seen.__setitem__("sem", tuple(o.shape))))
    feat = pol.encode(batch)
    for h in hooks:
        h.remove()
    n = cfg.data.num_points
    assert seen["stem"] == (3, n, 32)
    assert seen[1] == (3, n // 2, 64) and seen[2] == (3, n // 4, 128)
    assert seen["sem"] == (3, cfg.model.semantic_dim, n // 4)  # lifted at the fused stage's points
    assert seen[3] == (3, n // 8, 256) and seen[4] == (3, n // 16, 512) and seen[5] == (3, 512)
    assert feat.shape == (3, 512)
    out = pol.head_outputs(feat)
    assert out["trans"].shape == (3, 3) and out["rot"].shape == (3, 3, 72)
    assert out["open"].shape == (3, 2) and out["collide"].shape == (3, 2)
    assert pol.head[-1].out_features == HEAD_DIM == 223
    lo, hi = torch.tensor(cfg.model.bounds[:3]), torch.tensor(cfg.model.bounds[3:])
    c, s = (lo + hi) / 2, (hi - lo).max() / 2
    assert ((out["trans"] >= c - s - 1e-5) & (out["trans"] <= c + s + 1e-5)).all()
    loss, logs = pol(batch)
    assert loss.ndim == 0 and {"loss", "loss_trans", "loss_rot", "loss_open", "loss_collide"} <= set(logs)
    assert (
        abs(logs["loss"] - (300 * logs["loss_trans"] + logs["loss_rot"] + logs["loss_open"] + logs["loss_collide"]))
        < 1e-3
    )


def test_frozen_encoder_receives_no_gradient():
    cfg = small_cfg()
    cfg.model.language = True
    pol = build_policy(cfg)
    enc = pol.attach_encoder(build_encoder("random", 64))
    batch = _batch(cfg, 2)
    del batch[keys.B_IMAGE_FEATS], batch[keys.B_TEXT_EMB]  # force the encoder path
    batch[keys.B_RGB] = torch.randint(0, 255, (2, len(cfg.data.cameras), 64, 64, 3), dtype=torch.uint8)
    loss, _ = pol(batch)
    loss.backward()
    enc_params = list(enc.parameters())
    assert enc_params and all(p.grad is None and not p.requires_grad for p in enc_params)
    ids = {id(p) for p in pol.trainable_parameters()}
    assert not ids & {id(p) for p in enc_params}
    assert all(p.grad is not None for p in pol.fusion.semantic.parameters())
    assert not any(k.startswith("encoder.") for k in pol.checkpoint_state())
    assert not enc.training


def test_save_load_reproduces_outputs_exactly(tmp_path):
    cfg = small_cfg()
    pol = build_policy(cfg)
    batch = _batch(cfg, 4, seed=1)
    opt = torch.optim.AdamW(pol.trainable_parameters(), 1e-3)
    for _ in range(2):  # move weights and BN statistics away from their init
        loss, _ = pol(batch)
        opt.zero_grad()
        loss.backward()
        opt.step()
    pol.set_proprio_stats(torch.tensor([0.5, 0.02, 0.02, 0.0]), torch.tensor([0.5, 0.01, 0.01, 0.6]))
    torch.save({"config": cfg.to_dict(), "model": pol.checkpoint_state()}, tmp_path / "c.pt")
    state = torch.load(tmp_path / "c.pt", weights_only=True)
    from sgr.config import RunConfig

    pol2 = build_policy(RunConfig.from_dict(state["config"]))
    pol2.load_checkpoint_state(state["model"])
    pol.eval()
    pol2.eval()
    with torch.no_grad():
        a, b = pol.head_outputs(pol.encode(batch)), pol2.head_outputs(pol2.encode(batch))
    for k in a:
        assert torch.equal(a[k], b[k]), k
    with pytest.raises(ValueError):
        pol2.load_checkpoint_state({"bogus": torch.zeros(1)})


def test_predict_action_from_raw_observation(synth_ds):
    cfg = small_cfg()
    cfg.model.encoder_fingerprint = build_encoder("random", 64).fingerprint()
    pol = build_policy(cfg)
    with h5py.File(synth_ds / keys.SAMPLES_FILE, "r") as f:
        obs = {keys.obs_key(c, fld): f[keys.obs_key(c, fld)][0] for c in cfg.data.cameras for fld in keys.CAMERA_FIELDS}
        obs[keys.PROPRIO] = f[keys.PROPRIO][0]
        obs[keys.INSTRUCTION] = "reach the red ball"
        batched = {k: np.stack([v, v]) if not isinstance(v, str) else [v, v] for k, v in obs.items()}
    a = pol.predict_action(obs)
    assert isinstance(a, KeyframeAction)
    assert a.pos.shape == (3,) and a.quat.shape == (4,) and int(a.open) in (0, 1) and int(a.ignore_collisions) in (0, 1)
    assert abs(np.linalg.norm(a.quat) - 1) < 1e-5
    ab = pol.predict_action(batched)
    assert ab.pos.shape == (2, 3) and np.allclose(ab.pos[0], a.pos, atol=1e-5)
    assert pol.training  # restored


def test_wrong_encoder_weights_are_refused():
    cfg = small_cfg()
    cfg.model.encoder_fingerprint = "0123456789abcdef"
    pol = build_policy(cfg)
    with pytest.raises(ValueError, match="fingerprint"):
        pol.attach_encoder(build_encoder("random", 64))


@pytest.mark.parametrize("method", [m for m in method_names() if not get_method(m).weights])
def test_every_method_trains_a_step_and_decodes(method):
    cfg = small_cfg()
    cfg.model.set_method(method, cfg.train.preset)
    pol = build_policy(cfg)
    batch = synthetic_batch(cfg, get_method(method), 2, image_hw=(64, 64))
    loss, _ = pol(batch)
    loss.backward()
    pol.eval()
    with torch.no_grad():
        out = pol.head_outputs(pol.encode(batch))
    from sgr.data.action import decode_logits

    a = decode_logits(out["trans"], out["rot"], out["open"], out["collide"])
    assert a.quat.shape == (2, 4)


def test_translation_outside_the_workspace_still_learns_and_decodes_inside(synth_ds):
    cfg = small_cfg()
    cfg.model.encoder_fingerprint = build_encoder("random", 64).fingerprint()
    pol = build_policy(cfg)
    last = pol.head[-1]
    with torch.no_grad():
        last.weight[:3].zero_()
        last.bias[:3] = torch.tensor([3.0, -3.0, 3.0])  # 3 half-extents out: a clip would stop the gradient
    batch = _batch(cfg, 2)
    loss, _ = pol(batch)
    loss.backward()
    assert last.bias.grad[:3].abs().min() > 0
    with h5py.File(synth_ds / keys.SAMPLES_FILE, "r") as f:
        obs = {keys.obs_key(c, fld): f[keys.obs_key(c, fld)][0] for c in cfg.data.cameras for fld in keys.CAMERA_FIELDS}
        obs[keys.PROPRIO] = f[keys.PROPRIO][0]
        obs[keys.INSTRUCTION] = "reach the red ball"
    pos = pol.predict_action(obs).pos
    lo, hi = np.asarray(cfg.model.bounds[:3]), np.asarray(cfg.model.bounds[3:])
    np.testing.assert_allclose(pos, [hi[0], lo[1], hi[2]], atol=1e-5)


def test_constant_proprio_dims_are_centred_not_amplified():
    pol = build_policy(small_cfg())
    pol.set_proprio_stats(torch.tensor([1.0, 0.04, 0.04, 0.5]), torch.tensor([0.0, 2e-8, 0.01, 0.4]))
    z = pol.normalize_proprio(torch.tensor([[0.0, 0.0, 0.0, -1.0]]))  # closed gripper, a later timestep
    np.testing.assert_allclose(z[0].numpy(), [-1.0, -0.04, -4.0, -3.75], rtol=1e-5)
