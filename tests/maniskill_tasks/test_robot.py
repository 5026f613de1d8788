"""The Panda agent whose wrist-camera body is drawn as a box (``maniskill_tasks.robot``)."""

import xml.etree.ElementTree as ET
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import sapien
import trimesh
from mani_skill.agents.robots.panda.panda_wristcam import PandaWristCam
from transforms3d.euler import euler2mat

import maniskill_tasks  # noqa: F401
from maniskill_tasks import robot


def _camera_visual(urdf: str):
    return ET.parse(urdf).getroot().find(f"./link[@name='{robot.CAMERA_LINK}']/visual")


def test_box_covers_the_realsense_mesh_it_replaces():
    visual = _camera_visual(PandaWristCam.urdf_path)
    origin = visual.find("origin")
    rot = euler2mat(*map(float, origin.get("rpy").split()), axes="sxyz")
    mesh = trimesh.load(Path(PandaWristCam.urdf_path).parent / visual.find("geometry/mesh").get("filename"))
    pts = mesh.vertices @ rot.T + np.array(list(map(float, origin.get("xyz").split())))
    lo, hi = pts.min(0), pts.max(0)
    np.testing.assert_allclose((lo + hi) / 2, robot.CAMERA_BOX_CENTER, atol=5e-4)
    np.testing.assert_allclose(hi - lo, robot.CAMERA_BOX_SIZE, atol=5e-4)


def test_urdf_copy_differs_only_in_the_camera_visual():
    copy = ET.parse(robot.box_camera_urdf()).getroot()
    orig = ET.parse(PandaWristCam.urdf_path).getroot()
    assert [link.get("name") for link in copy.iter("link")] == [link.get("name") for link in orig.iter("link")]
    assert ET.tostring(copy.find("./link[@name='panda_hand']")) == ET.tostring(orig.find("./link[@name='panda_hand']"))
    box = _camera_visual(robot.box_camera_urdf()).find("geometry/box")
    assert tuple(map(float, box.get("size").split())) == robot.CAMERA_BOX_SIZE
    assert Path(robot.box_camera_urdf()).with_suffix(".srdf").is_file()  # mplib reads it beside the URDF
    for mesh in copy.iter("mesh"):  # relative paths resolve through the links beside the copy
        assert (Path(robot.box_camera_urdf()).parent / mesh.get("filename")).is_file()


@pytest.mark.render
def test_env_draws_the_camera_with_a_box_and_keeps_its_rest_pose():
    env = gym.make("ReachTarget-v1", obs_mode="none")
    env.reset(seed=0)
    base = env.unwrapped
    assert base.agent.uid == robot.UID
    link = base.agent.robot.links_map[robot.CAMERA_LINK]._objs[0].entity
    body = link.find_component_by_type(sapien.render.RenderBodyComponent)
    triangles = sum(len(p.get_triangles()) for s in body.render_shapes for p in s.parts)
    assert triangles == 12
    qpos = base.agent.robot.get_qpos()[0].cpu().numpy()
    np.testing.assert_allclose(qpos, robot.REST_QPOS, atol=0.1)  # 0.02 rad noise
    assert not np.allclose(qpos[:7], robot.REST_QPOS[:7])
    env.close()
