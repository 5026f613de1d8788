"""sgr.predict: a keyframe action from saved frames of any size, and one line for bad frames."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from sgr_testutils import small_cfg

from sgr.data import keys

pytestmark = pytest.mark.render
REPO = Path(__file__).resolve().parents[2]
CAM = "front"


def _observation(env, seed):
    from demos.observations import camera_arrays, proprio_vector

    env.reset(seed=seed)
    base = env.unwrapped
    obs = {keys.obs_key(CAM, f): v for f, v in camera_arrays(base.get_obs(), (CAM,))[CAM].items()}
    qpos = base.agent.robot.get_qpos()[0].cpu().numpy()
    obs[keys.PROPRIO] = proprio_vector(qpos, True, 0, base.MAX_DECISIONS)
    obs[keys.INSTRUCTION] = base.instructions[0]
    return obs


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    """A checkpoint of 96 x 96 front frames (an SGRv2, whose action is a weighted mean of its points:
    it moves with the geometry), the simulator's 96 x 96 observation of a ReachShape scene, and
    the same scene rendered at 640 x 480 saved as frames. 480 / 96 = 5, an odd scale: the
    nearest-neighbour resize hits the pixel centres of the 96 x 96 camera."""
    import gymnasium as gym

    import maniskill_tasks  # noqa: F401
    from sgr.checkpoint import save_checkpoint
    from sgr.config import RunConfig
    from sgr.nn.encoders import build_encoder
    from sgr.policies import build_policy

    tmp = tmp_path_factory.mktemp("predict")
    cfg = small_cfg(cameras=(CAM,), camera_size=(96, 96))
    cfg.model.language = True
    cfg.model.set_method("sgrv2", cfg.train.preset)
    cfg.model.bounds = (-0.4, -0.4, 0.0, 0.4, 0.4, 0.6)
    cfg.model.encoder_fingerprint = build_encoder("random", 64).fingerprint()
    cfg = RunConfig.from_dict(cfg.to_dict())
    torch.manual_seed(0)
    policy = build_policy(cfg)
    opt = torch.optim.AdamW(policy.trainable_parameters())
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda s: 1.0)
    ckpt = save_checkpoint(tmp / "run", 1, cfg, policy, opt, sched)
    kw = dict(obs_mode="rgb+depth", control_mode="pd_joint_pos", cameras=(CAM,))
    small = gym.make("ReachShape-v1", camera_size=96, **kw)
    big = gym.make("ReachShape-v1", sensor_configs=dict(width=640, height=480), **kw)
    sim, frames = _observation(small, 3), _observation(big, 3)
    small.close()
    big.close()
    assert frames[keys.obs_key(CAM, keys.RGB)].shape == (480, 640, 3)
    path = tmp / "frames.npz"
    np.savez(path, **frames)
    return ckpt, sim, frames, path, tmp


def _predict(capsys, *argv):
    from sgr.predict import main

    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def test_action_from_640x480_frames_is_the_simulators(scene, capsys):
    from sgr.checkpoint import load_policy

    ckpt, sim, frames, path, _ = scene
    code, out, err = _predict(capsys, "--checkpoint", ckpt, "--frames", path, "--device", "cpu")
    assert code == 0, err
    got = json.loads(out)
    assert set(got) == {"pos", "quat", "open", "ignore_collisions", "action"} and len(got["action"]) == 9
    policy = load_policy(ckpt)
    want = policy.predict_action(sim)
    # the 640 x 480 frame, centre-cropped to 480 x 480 and resized to 96 x 96, is what the 96 x 96
    # camera sees: the same action (measured: within 3 micrometres) ...
    assert np.linalg.norm(np.asarray(got["pos"]) - want.pos) < 1e-3, (got["pos"], want.pos)
    assert np.allclose(got["quat"], want.quat, atol=1e-4) and got["open"] == int(want.open)
    # ... and the crop matters: with its offset left out of the intrinsics the points, and the
    # action, move (measured: 6-8 cm)
    forgot = dict(frames)
    k = frames[keys.obs_key(CAM, keys.INTRINSIC)].copy()
    k[0, 2] -= 80  # (640 - 480) / 2
    forgot[keys.obs_key(CAM, keys.INTRINSIC)] = k
    assert np.linalg.norm(policy.predict_action(forgot).pos - want.pos) > 0.02
    assert got["action"][:3] == got["pos"] and got["action"][3:7] == got["quat"]
    # depth in uint16 millimetres with --depth-scale gives the same action as metres
    mm = dict(frames)
    mm[keys.obs_key(CAM, keys.DEPTH)] = np.round(frames[keys.obs_key(CAM, keys.DEPTH)] * 1000).astype(np.uint16)
    np.savez(path.with_name("mm.npz"), **mm)
    code, out2, _ = _predict(
        capsys, "--checkpoint", ckpt, "--frames", path.with_name("mm.npz"), "--depth-scale", "0.001"
    )
    assert code == 0 and np.allclose(json.loads(out2)["pos"], got["pos"], atol=0.005)


@pytest.mark.parametrize(
    "change, needle",
    [
        ("drop-camera", "obs/front/rgb"),
        ("float-rgb", "uint8"),
        ("no-intrinsics", "obs/front/intrinsic_cv"),
        ("no-instruction", "instruction"),
        ("empty-image", "at least 1 x 1 pixels"),
        ("no-depth", "0 points of the cameras"),
        ("one-pixel", "MIN_VALID_POINTS=32"),
        ("device-tpu", "--device tpu: not a device"),
    ],
)
def test_bad_frames_are_one_line_and_exit_2(scene, capsys, change, needle):
    ckpt, _, frames, _, tmp = scene
    bad = dict(frames)
    if change == "drop-camera":
        for f in (keys.RGB, keys.DEPTH, keys.INTRINSIC, keys.EXTRINSIC):
            del bad[keys.obs_key(CAM, f)]
    elif change == "float-rgb":
        bad[keys.obs_key(CAM, keys.RGB)] = bad[keys.obs_key(CAM, keys.RGB)].astype(np.float32)
    elif change == "no-intrinsics":
        del bad[keys.obs_key(CAM, keys.INTRINSIC)]
    elif change == "empty-image":  # a ZeroDivisionError once
        bad[keys.obs_key(CAM, keys.RGB)] = np.zeros((0, 0, 3), np.uint8)
        bad[keys.obs_key(CAM, keys.DEPTH)] = np.zeros((0, 0), np.float32)
    elif change == "no-depth":  # every pixel without a return: once the box's corner as the action
        bad[keys.obs_key(CAM, keys.DEPTH)] = np.full_like(bad[keys.obs_key(CAM, keys.DEPTH)], np.nan)
    elif change == "one-pixel":
        bad[keys.obs_key(CAM, keys.RGB)] = bad[keys.obs_key(CAM, keys.RGB)][:1, :1]
        bad[keys.obs_key(CAM, keys.DEPTH)] = bad[keys.obs_key(CAM, keys.DEPTH)][:1, :1]
    elif change == "no-instruction":
        del bad[keys.INSTRUCTION]
    path = tmp / f"{change}.npz"
    np.savez(path, **bad)
    device = ["--device", "tpu"] if change == "device-tpu" else []
    code, out, err = _predict(capsys, "--checkpoint", ckpt, "--frames", path, *device)
    lines = err.strip().splitlines()
    assert code == 2 and not out and len(lines) == 1 and lines[0].startswith("error:") and needle in lines[0], err


@pytest.mark.e2e
def test_missing_files_in_a_real_process(scene, tmp_path):
    ckpt, _, _, path, _ = scene
    for args, needle in (
        (["--checkpoint", ckpt, "--frames", tmp_path / "none.npz"], "no such file"),
        (["--checkpoint", tmp_path / "none.pt", "--frames", path], "--checkpoint"),
    ):
        res = subprocess.run(
            [sys.executable, "-m", "sgr.predict", *map(str, args)],
            capture_output=True,
            text=True,
            cwd=REPO,
            timeout=300,
        )
        assert res.returncode == 2 and "Traceback" not in res.stderr, res.stderr
        assert len(res.stderr.strip().splitlines()) == 1 and needle in res.stderr
