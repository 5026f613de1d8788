"""The Panda with its wrist camera, drawn with a box for the camera body.

ManiSkill's ``panda_wristcam`` draws the RealSense body on the wrist with ``d415.stl``,
425,160 triangles: 2.7 times the rest of the robot and the table together. The software
renderer here (lavapipe) pays for every triangle in every camera, whatever the image
size, so that one mesh made a 128x128 (or even 16x16) view cost about 130 ms instead of
about 60 ms. This agent is ManiSkill's ``PandaWristCam`` (same joints, controllers,
collision shapes and wrist camera) loaded from a copy of its URDF whose camera visual
is the box its collision shape already is (2 x 9.9 x 2.3 cm). The wrist camera sits
inside that box and never sees it; the static cameras see a grey box.

The URDF and SRDF copies are written once to ``$SGR_CACHE/robots/<hash of the ManiSkill
install>``, beside links to ManiSkill's mesh folders, so SAPIEN and mplib (which reads
``<urdf>.srdf`` beside the URDF and resolves meshes against its folder) both load them.
"""

from __future__ import annotations

import functools
import hashlib
import os
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
from mani_skill.agents.registration import register_agent
from mani_skill.agents.robots.panda.panda_wristcam import PandaWristCam

from maniskill_tasks.assets import cache_root

UID = "panda_wristcam_box"
REST_QPOS = np.array([0.0, np.pi / 8, 0, -np.pi * 5 / 8, 0, np.pi * 3 / 4, -np.pi / 4, 0.04, 0.04])
"""Reset joint angles (7 arm joints, 2 fingers), ManiSkill's ``TableSceneBuilder`` pose for ``panda_wristcam``."""
CAMERA_LINK = "camera_link"
CAMERA_MESH = "d415.stl"
CAMERA_BOX_SIZE = (0.02005, 0.0989, 0.023)
CAMERA_BOX_CENTER = (-0.010025, -0.02, 0.0)
"""d415.stl's bounding box in ``camera_link``'s frame (m): the mesh spans 9.89 x 2.3 x
2.005 cm in its own frame, which the visual's origin (rpy 90, 0, 90; xyz 0, -0.02, 0)
turns onto these axes."""


def _cache_dir(src: Path) -> Path:
    """One folder per ManiSkill install, so two environments sharing a cache never clash."""
    path = cache_root() / "robots" / hashlib.sha1(str(src.resolve()).encode()).hexdigest()[:10]
    path.mkdir(parents=True, exist_ok=True)
    return path


def _write_once(path: Path, text: str) -> None:
    if path.is_file() and path.read_text() == text:
        return
    tmp = path.with_suffix(f".{os.getpid()}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def _link_once(link: Path, target: Path) -> None:
    if link.is_symlink() and link.resolve() == target.resolve():
        return
    tmp = link.with_name(f".{link.name}.{os.getpid()}.tmp")
    tmp.unlink(missing_ok=True)
    tmp.symlink_to(target, target_is_directory=True)
    os.replace(tmp, link)


@functools.cache
def box_camera_urdf() -> str:
    """Path of the URDF copy (written on first use); its ``.srdf`` lies beside it."""
    src = Path(PandaWristCam.urdf_path)
    root = ET.fromstring(src.read_text())
    visual = root.find(f"./link[@name='{CAMERA_LINK}']/visual")
    mesh = None if visual is None else visual.find("./geometry/mesh")
    if mesh is None or not mesh.get("filename", "").endswith(CAMERA_MESH):
        raise RuntimeError(
            f"{src}: {CAMERA_LINK} is not drawn with {CAMERA_MESH}; this ManiSkill's "
            f"panda_wristcam differs from 3.0.1's"
        )
    visual.find("origin").attrib.update(rpy="0 0 0", xyz=" ".join(map(str, CAMERA_BOX_CENTER)))
    geometry = visual.find("geometry")
    geometry.remove(mesh)
    ET.SubElement(geometry, "box", size=" ".join(map(str, CAMERA_BOX_SIZE)))
    out = _cache_dir(src) / f"{UID}.urdf"
    # mesh paths stay relative (mplib resolves every path against the URDF's folder), so the
    # copy's folder links to the mesh folders of ManiSkill's asset tree
    for top in sorted({Path(m.get("filename", "")).parts[0] for m in root.iter("mesh")}):
        _link_once(out.parent / top, src.parent / top)
    text = ET.tostring(root, encoding="unicode")
    _write_once(out, text)
    _write_once(out.with_suffix(".srdf"), src.with_suffix(".srdf").read_text())
    return str(out)


HAND_CAMERA_FAR = 10.0
"""m: the wrist camera's far plane, as the static cameras' (``panda_wristcam`` sets 100 m). ManiSkill
writes depth as int16 millimetres, so a surface past 32.767 m wraps: to a negative value up to
65.5 m, and past it onto a false near surface. With the far plane inside the int16 range
nothing wraps."""


@register_agent()
class PandaWristCamBox(PandaWristCam):
    """``panda_wristcam`` whose camera body is drawn as a box (see the module docstring), its
    camera's far plane at ``HAND_CAMERA_FAR``."""

    uid = UID

    @property
    def urdf_path(self) -> str:
        return box_camera_urdf()

    @property
    def _sensor_configs(self):
        import dataclasses

        return [dataclasses.replace(c, far=HAND_CAMERA_FAR) for c in super()._sensor_configs]
