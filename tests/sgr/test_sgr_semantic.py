import pytest
import torch
import torch.nn.functional as F

from sgr.nn.encoders import EncoderUnavailable, build_encoder, encoder_class, encoder_names
from sgr.nn.encoders.base import preprocess_images
from sgr.nn.semantic import SemanticBranch, bilinear_lift


def test_bilinear_lift_equals_upsample_then_index():
    g = torch.Generator().manual_seed(0)
    b, k, c, h, w, hh, ww = 2, 3, 5, 4, 6, 32, 48
    maps = torch.randn(b, k, c, h, w, generator=g)
    pix = torch.stack(
        [
            torch.randint(0, k, (b, 70), generator=g),
            torch.randint(0, hh, (b, 70), generator=g),
            torch.randint(0, ww, (b, 70), generator=g),
        ],
        -1,
    )
    out = bilinear_lift(maps, pix, (hh, ww))
    up = F.interpolate(maps.view(b * k, c, h, w), (hh, ww), mode="bilinear", align_corners=False).view(b, k, c, hh, ww)
    ref = torch.stack([up[i, pix[i, :, 0], :, pix[i, :, 1], pix[i, :, 2]].T for i in range(b)])
    assert out.shape == (b, c, 70)
    assert torch.allclose(out, ref, atol=1e-5)


@pytest.mark.parametrize("language,proj", [(False, True), (True, True), (True, False)])
def test_semantic_branch_shapes(language, proj):
    c, d = (32, 32) if not proj else (32, 16)
    br = SemanticBranch(c, d, 24, language, proj)
    feats = torch.rand(2, 4, c, 8, 8)
    text = torch.randn(2, d) if language else None
    pix = torch.zeros(2, 10, 3, dtype=torch.long)
    out = br(feats, text, pix, (64, 64))
    assert out.shape == (2, 24, 10)
    assert (out >= 0).all()  # ReLU after the 1x1 conv
    if language:
        s = br.score_map(feats, text)
        assert s.shape == (2, 4, 1, 8, 8) and s.abs().max() <= 1 + 1e-5
        with pytest.raises(ValueError):
            br(feats, None, pix, (64, 64))


def test_feature_drop_zeroes_whole_samples_in_training_only():
    """The official SGR's feat_drop: one draw a sample zeroes its maps on every camera, after the
    1x1 conv and ReLU; eval mode and p = 0 leave the branch as it was."""
    torch.manual_seed(0)
    plain = SemanticBranch(32, 16, 24, True, True)
    drop = SemanticBranch(32, 16, 24, True, True, feat_drop=0.5)
    drop.load_state_dict(plain.state_dict())
    feats, text = torch.rand(64, 4, 32, 8, 8), torch.randn(64, 16)
    ref = plain.feature_maps(feats, text)
    torch.manual_seed(1)
    out = drop.feature_maps(feats, text)
    zero = out.flatten(1).abs().sum(1) == 0
    assert torch.equal(out[~zero], ref[~zero]) and 16 < int(zero.sum()) < 48  # about half the 64 samples
    assert (ref.flatten(1).abs().sum(1) > 0).all()  # those were not zero before the drop
    torch.manual_seed(1)
    assert torch.equal(drop.feature_maps(feats, text), out)  # torch's generator: reproducible
    drop.eval()
    assert torch.equal(drop.feature_maps(feats, text), ref)
    always = SemanticBranch(32, 16, 24, True, True, feat_drop=1.0)
    pix = torch.zeros(64, 10, 3, dtype=torch.long)
    assert always(feats, text, pix, (64, 64)).abs().sum() == 0
    for bad in (-0.1, 1.5):
        with pytest.raises(ValueError, match="feat_drop must be a probability"):
            SemanticBranch(32, 16, 24, True, True, feat_drop=bad)


def test_registry_and_random_encoder_is_frozen():
    assert set(encoder_names()) == {"clip-rn50", "effnet-lite0", "effnet-lite0-s16", "random"}
    enc = build_encoder("random", 64)
    assert all(not p.requires_grad for p in enc.parameters())
    enc.train()
    assert not enc.training
    d = enc.dense(torch.randint(0, 255, (3, 48, 48, 3), dtype=torch.uint8))
    assert d.shape == (3, 32, 8, 8) and encoder_class("random").feature_hw(64) == (8, 8)
    t = enc.encode_text(["reach the red ball", "reach the red ball", "open the door"])
    assert t.shape == (3, 32) and torch.allclose(t[0], t[1]) and not torch.allclose(t[0], t[2])
    assert enc.fingerprint() == build_encoder("random", 64).fingerprint()


def test_text_embeddings_are_memoised_per_sentence(monkeypatch):
    enc = build_encoder("random", 64)
    fresh = enc.encode_text(["open the door", "reach the red ball"])
    calls = []
    real = enc._text
    monkeypatch.setattr(enc, "_text", lambda texts: calls.append(list(texts)) or real(texts))
    again = enc.encode_text(["reach the red ball", "open the door", "reach the red ball"])
    assert calls == []  # every sentence came from the memo
    assert torch.equal(again[0], fresh[1]) and torch.equal(again[1], fresh[0])
    enc.encode_text(["close the fridge", "close the fridge", "open the door"])
    assert calls == [["close the fridge"]]  # only the new sentence, once
    monkeypatch.setattr(type(enc), "TEXT_MEMO_SIZE", 2)
    enc.encode_text(["turn the tap"])
    assert list(enc._text_memo) == ["close the fridge", "turn the tap"]  # the oldest were dropped


def test_effnet_lite0_loads_offline():
    enc = build_encoder("effnet-lite0", 128)
    d = enc.dense(torch.zeros(1, 64, 64, 3, dtype=torch.uint8))
    assert d.shape == (1, 1280, 4, 4) and torch.isfinite(d).all()
    assert all(not p.requires_grad for p in enc.parameters())


def test_effnet_lite0_s16_is_the_same_network_read_at_its_stride_16_stage():
    full = build_encoder("effnet-lite0", 128)
    s16 = build_encoder("effnet-lite0-s16", 128)
    assert encoder_class("effnet-lite0-s16").feature_hw(128) == (8, 8) and s16.dense_dim(False) == 112
    rgb = torch.randint(0, 256, (2, 96, 96, 3), dtype=torch.uint8)  # resized to 128 by both
    with torch.no_grad():
        got = s16.dense(rgb)
        x = preprocess_images(rgb, full.mean, full.std, 128)
        net = full.net
        x = net._swish(net._bn0(net._conv_stem(x)))
        for block in net._blocks[:11]:
            x = block(x)
    assert got.shape == (2, 112, 8, 8) and torch.allclose(got, x, atol=1e-5)
    assert s16.fingerprint() != full.fingerprint()  # a cache of one is never read as the other's


def test_missing_clip_checkpoint_is_one_line(tmp_path):
    with pytest.raises(EncoderUnavailable) as e:
        build_encoder("clip-rn50", clip_weights=str(tmp_path / "RN50.pt"))
    msg = str(e.value)
    assert "\n" not in msg and "does not exist" in msg and "--clip-weights" in msg


@pytest.mark.slow
def test_clip_rn50_from_local_state_dict(tmp_path):
    """The clip-rn50 path end to end with a local open_clip state dict (random weights, ~400 MB)."""
    import open_clip

    model = open_clip.create_model("RN50-quickgelu", pretrained=None)
    path = tmp_path / "rn50.pt"
    torch.save(model.state_dict(), path)
    enc = build_encoder("clip-rn50", 256, clip_weights=str(path))
    x = torch.randint(0, 255, (1, 128, 128, 3), dtype=torch.uint8)
    assert enc.dense(x).shape == (1, 2048, 8, 8)
    g = enc.dense(x, grounded=True)
    assert g.shape == (1, 1024, 8, 8)
    # C_l(C_v(x)) equals the attention pool's v_proj then c_proj at every location
    pool = model.visual.attnpool
    feat = enc._trunk(
        (
            (
                torch.nn.functional.interpolate(
                    x.permute(0, 3, 1, 2).float() / 255, (256, 256), mode="bilinear", align_corners=False
                )
                - enc.mean.view(1, 3, 1, 1)
            )
            / enc.std.view(1, 3, 1, 1)
        )
    )
    ref = pool.c_proj(pool.v_proj(feat.permute(0, 2, 3, 1))).permute(0, 3, 1, 2)
    assert torch.allclose(g, ref, atol=1e-3)
    assert enc.encode_text(["open the fridge"]).shape == (1, 1024)


@pytest.mark.e2e
def test_fingerprint_is_exact_and_independent_of_torch_threads():
    """Pool workers run with one torch thread; their fingerprint must match the trainer's."""
    import subprocess
    import sys

    code = (
        "import sys, torch; torch.set_num_threads(int(sys.argv[1])); from sgr.nn.encoders import build_encoder; "
        "print(build_encoder('effnet-lite0', 128).fingerprint())"
    )
    prints = {
        subprocess.run(
            [sys.executable, "-c", code, str(n)], capture_output=True, text=True, check=True, timeout=300
        ).stdout.strip()
        for n in (1, 2)
    }
    assert len(prints) == 1
    enc = build_encoder("effnet-lite0", 128)
    assert prints == {enc.fingerprint()}
    with torch.no_grad():
        p = next(enc.parameters())
        p.view(-1)[0] = torch.nextafter(p.view(-1)[0], torch.tensor(float("inf")))  # one ulp
    assert enc.fingerprint() not in prints
