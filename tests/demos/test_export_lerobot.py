"""demos.export_lerobot: a LeRobotDataset v3.0 that reads back with pyarrow and the project's video reader."""

import json

import numpy as np
import pytest

pytestmark = pytest.mark.render


@pytest.fixture(scope="module")
def exported(demo_root, tmp_path_factory):
    from demos.export_lerobot import export

    out = tmp_path_factory.mktemp("lerobot") / "ReachShape"
    info = export(demo_root / "ReachShape-v1", out, camera_size=32, cameras=["front", "hand_camera"], fps=20)
    return demo_root / "ReachShape-v1", out, info


def test_layout_and_info_are_lerobot_v3(exported):
    _, out, info = exported
    for rel in (
        "meta/info.json",
        "meta/stats.json",
        "meta/tasks.parquet",
        "meta/episodes/chunk-000/file-000.parquet",
        "data/chunk-000/file-000.parquet",
    ):
        assert (out / rel).is_file(), rel
    assert info == json.loads((out / "meta" / "info.json").read_text())
    assert info["codebase_version"] == "v3.0" and info["total_episodes"] == 2 and info["robot_type"] == "panda"
    assert info["data_path"] == "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
    assert info["video_path"] == "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
    feats = info["features"]
    for k in ("action", "observation.state", "timestamp", "frame_index", "episode_index", "index", "task_index"):
        assert k in feats, k
    assert feats["keyframe"]["dtype"] == "bool"
    for cam in ("front", "hand_camera"):
        f = feats[f"observation.images.{cam}"]
        assert f["dtype"] == "video" and f["shape"] == [32, 32, 3]
    assert not list(out.parent.glob(".*.partial"))  # nothing left beside it


def test_frames_tasks_and_keyframes_read_back(exported):
    import cv2
    import h5py
    import pyarrow.parquet as pq

    demos, out, info = exported
    data = pq.read_table(out / "data" / "chunk-000" / "file-000.parquet").to_pandas()
    episodes = pq.read_table(out / "meta" / "episodes" / "chunk-000" / "file-000.parquet").to_pandas()
    tasks = pq.read_table(out / "meta" / "tasks.parquet").to_pandas()
    assert len(data) == info["total_frames"] == int(episodes["length"].sum())
    assert list(data["index"]) == list(range(len(data)))
    meta = json.loads((demos / "trajectories.json").read_text())
    logged = json.loads((demos / "keyframes.json").read_text())
    with h5py.File(demos / "trajectories.h5", "r") as f:
        for e, ep in enumerate(meta["episodes"]):
            rows = data[data["episode_index"] == e]
            actions = f[f"traj_{ep['episode_id']}"]["actions"][:]
            assert len(rows) == len(actions)
            assert np.allclose(np.stack(rows["action"].to_numpy()), actions, atol=1e-6)
            # the episode's own instruction is its task, consistently in the three places
            instruction = rows["task"].iloc[0]
            assert (rows["task"] == instruction).all() and instruction.startswith(
                ("reach the", "touch the", "move the gripper to the")
            )
            assert list(episodes.loc[episodes["episode_index"] == e, "tasks"].iloc[0]) == [instruction]
            assert tasks.loc[instruction, "task_index"] == rows["task_index"].iloc[0]
            # keyframes: the planner's steps, as a column and per episode
            steps = [k["step"] for k in logged[str(ep["episode_seed"])]]
            assert list(episodes.loc[episodes["episode_index"] == e, "keyframes"].iloc[0]) == steps
            assert sorted(rows.loc[rows["keyframe"], "frame_index"]) == [s for s in steps if s < len(actions)]
            for cam in ("front", "hand_camera"):
                video = out / "videos" / f"observation.images.{cam}" / "chunk-000" / f"file-{e:03d}.mp4"
                cap = cv2.VideoCapture(str(video))
                frames = []
                ok, frame = cap.read()
                while ok:
                    frames.append(frame)
                    ok, frame = cap.read()
                cap.release()
                assert len(frames) == len(actions) and frames[0].shape == (32, 32, 3), (cam, len(frames))
                assert np.stack(frames).std() > 1.0  # an image, not a blank


def test_bad_input_is_one_line(demo_root, tmp_path, capsys):
    from demos.export_lerobot import main

    for args, needle in (
        (["--demos", str(tmp_path / "none"), "--out", str(tmp_path / "o")], "no trajectories.h5"),
        (["--demos", str(demo_root / "ReachShape-v1"), "--out", str(tmp_path), "--camera-size", "32"], "exists"),
        (
            ["--demos", str(demo_root / "ReachShape-v1"), "--out", str(tmp_path / "o"), "--camera-size", "8"],
            "at least 16",
        ),
    ):
        assert main(args) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("error:") and needle in err[0], err
