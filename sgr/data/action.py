"""Keyframe actions: encode and decode, shared by the policy, the dataset builder and the evaluator.

A keyframe action has four parts (PerAct / SGR):

* ``pos``  (..., 3) TCP position in the world frame, metres;
* ``quat`` (..., 4) TCP orientation, wxyz (SAPIEN convention), equivalently
  ``rot_bins`` (..., 3) int64: extrinsic Euler xyz angles (scipy's ``"xyz"``,
  ``R = Rz(z) @ Ry(y) @ Rx(x)``) discretised into ``ROT_BINS = 72`` bins of
  ``ROT_RESOLUTION_DEG = 5`` degrees per axis; bin ``b`` is centred on
  ``b * 5 - 180`` degrees, so a round trip is exact to 2.5 degrees per angle;
* ``open`` (...,) int64 gripper open 0/1;
* ``ignore_collisions`` (...,) int64 0/1.

Every function accepts numpy arrays or torch tensors and answers in the type it
was given (numpy in -> numpy out), so ``demos/`` and ``eval/`` can call it without torch
code of their own. Angles are radians unless a name says ``_deg``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from sgr.data import keys

ROT_RESOLUTION_DEG = keys.ROT_RESOLUTION_DEG
ROT_BINS = keys.ROT_BINS
_RES = math.radians(ROT_RESOLUTION_DEG)


def _to_torch(x: Any, floating: bool = False) -> tuple[torch.Tensor, bool]:
    """(tensor, came_from_numpy). numpy floats compute in float64; ``floating`` casts integers."""
    if isinstance(x, torch.Tensor):
        if floating and not x.is_floating_point():
            x = x.to(torch.get_default_dtype())
        return x, False
    t = torch.as_tensor(np.asarray(x))
    if t.is_floating_point() or floating:
        t = t.to(torch.float64)
    return t, True


def _out(t: torch.Tensor, as_numpy: bool, dtype: Any = None) -> Any:
    if not as_numpy:
        return t
    arr = t.detach().cpu().numpy()
    return arr.astype(dtype) if dtype is not None else arr


# --------------------------------------------------------------------------- quaternions
def quat_normalize(quat: Any) -> Any:
    """Unit quaternion with non-negative w. (..., 4) wxyz -> (..., 4) wxyz."""
    q, np_in = _to_torch(quat, True)
    q = q / q.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    q = torch.where(q[..., :1] < 0, -q, q)
    return _out(q, np_in)


def quat_multiply(q1: Any, q2: Any) -> Any:
    """Hamilton product ``q1 * q2`` (apply q2 first, then q1). (..., 4) wxyz each."""
    a, np_in = _to_torch(q1, True)
    b, _ = _to_torch(q2, True)
    b = b.to(a)
    w1, x1, y1, z1 = a.unbind(-1)
    w2, x2, y2, z2 = b.unbind(-1)
    q = torch.stack(
        [
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
        ],
        -1,
    )
    return _out(q, np_in)


def quat_to_matrix(quat: Any) -> Any:
    """Rotation matrices of quaternions. (..., 4) wxyz -> (..., 3, 3)."""
    q, np_in = _to_torch(quat, True)
    q = q / q.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    w, x, y, z = q.unbind(-1)
    m = torch.stack(
        [
            1 - 2 * (y * y + z * z),
            2 * (x * y - w * z),
            2 * (x * z + w * y),
            2 * (x * y + w * z),
            1 - 2 * (x * x + z * z),
            2 * (y * z - w * x),
            2 * (x * z - w * y),
            2 * (y * z + w * x),
            1 - 2 * (x * x + y * y),
        ],
        -1,
    ).reshape(q.shape[:-1] + (3, 3))
    return _out(m, np_in)


def matrix_to_quat(matrix: Any) -> Any:
    """Quaternions of rotation matrices (Shepperd's method). (..., 3, 3) -> (..., 4) wxyz, w >= 0."""
    m, np_in = _to_torch(matrix, True)
    m00, m01, m02 = m[..., 0, 0], m[..., 0, 1], m[..., 0, 2]
    m10, m11, m12 = m[..., 1, 0], m[..., 1, 1], m[..., 1, 2]
    m20, m21, m22 = m[..., 2, 0], m[..., 2, 1], m[..., 2, 2]
    trace = m00 + m11 + m22
    # four candidate solutions, each well conditioned where its pivot is largest
    cands = torch.stack(
        [
            torch.stack([1 + trace, m21 - m12, m02 - m20, m10 - m01], -1),
            torch.stack([m21 - m12, 1 + m00 - m11 - m22, m01 + m10, m02 + m20], -1),
            torch.stack([m02 - m20, m01 + m10, 1 - m00 + m11 - m22, m12 + m21], -1),
            torch.stack([m10 - m01, m02 + m20, m12 + m21, 1 - m00 - m11 + m22], -1),
        ],
        -2,
    )  # (..., 4, 4)
    pivots = torch.stack([trace, m00, m11, m22], -1)
    best = pivots.argmax(-1)
    q = torch.gather(cands, -2, best[..., None, None].expand(best.shape + (1, 4))).squeeze(-2)
    return _out(quat_normalize(q), np_in)


def quat_from_axis_angle(axis: Any, angle: Any) -> Any:
    """Quaternion rotating by ``angle`` (...,) radians about unit ``axis`` (..., 3) -> (..., 4) wxyz."""
    ax, np_in = _to_torch(axis, True)
    an, _ = _to_torch(angle, True)
    an = an.to(ax)
    ax = ax / ax.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    half = an[..., None] / 2
    q = torch.cat([torch.cos(half), torch.sin(half) * ax], -1)
    return _out(q, np_in)


def quat_angle_between(q1: Any, q2: Any) -> Any:
    """Geodesic angle (radians) between two orientations. (..., 4) each -> (...,)."""
    a, np_in = _to_torch(q1, True)
    b, _ = _to_torch(q2, True)
    a = a / a.norm(dim=-1, keepdim=True)
    b = b.to(a) / b.to(a).norm(dim=-1, keepdim=True)
    dot = (a * b).sum(-1).abs().clamp(max=1.0)
    return _out(2 * torch.acos(dot), np_in)


# --------------------------------------------------------------------------- Euler xyz
def matrix_to_euler(matrix: Any) -> Any:
    """Extrinsic Euler xyz angles of ``R = Rz(z) Ry(y) Rx(x)``. (..., 3, 3) -> (..., 3) radians.

    x, z in (-pi, pi], y in [-pi/2, pi/2]; at gimbal lock (|y| = pi/2) x is set to 0.
    """
    m, np_in = _to_torch(matrix, True)
    cy = torch.sqrt(m[..., 0, 0] ** 2 + m[..., 1, 0] ** 2)
    y = torch.atan2(-m[..., 2, 0], cy)
    locked = cy < 1e-6
    x = torch.where(locked, torch.zeros_like(y), torch.atan2(m[..., 2, 1], m[..., 2, 2]))
    z = torch.where(locked, torch.atan2(-m[..., 0, 1], m[..., 1, 1]), torch.atan2(m[..., 1, 0], m[..., 0, 0]))
    return _out(torch.stack([x, y, z], -1), np_in)


def euler_to_matrix(euler: Any) -> Any:
    """``Rz(z) @ Ry(y) @ Rx(x)`` of extrinsic Euler xyz angles. (..., 3) radians -> (..., 3, 3)."""
    e, np_in = _to_torch(euler, True)
    x, y, z = e.unbind(-1)
    cx, sx, cy, sy, cz, sz = x.cos(), x.sin(), y.cos(), y.sin(), z.cos(), z.sin()
    m = torch.stack(
        [
            cy * cz,
            sx * sy * cz - cx * sz,
            cx * sy * cz + sx * sz,
            cy * sz,
            sx * sy * sz + cx * cz,
            cx * sy * sz - sx * cz,
            -sy,
            sx * cy,
            cx * cy,
        ],
        -1,
    ).reshape(e.shape[:-1] + (3, 3))
    return _out(m, np_in)


def quat_to_euler(quat: Any) -> Any:
    """(..., 4) wxyz -> (..., 3) extrinsic Euler xyz radians."""
    q, np_in = _to_torch(quat, True)
    return _out(matrix_to_euler(quat_to_matrix(q)), np_in)


def euler_to_quat(euler: Any) -> Any:
    """(..., 3) extrinsic Euler xyz radians -> (..., 4) wxyz with w >= 0."""
    e, np_in = _to_torch(euler, True)
    return _out(matrix_to_quat(euler_to_matrix(e)), np_in)


# --------------------------------------------------------------------------- rotation bins
def bin_centres(deg: bool = False) -> torch.Tensor:
    """Angle at the centre of every rotation bin: (72,) ``b * 5 - 180`` degrees (radians unless deg)."""
    c = torch.arange(ROT_BINS, dtype=torch.float64) * ROT_RESOLUTION_DEG - 180.0
    return c if deg else torch.deg2rad(c)


def euler_to_bins(euler: Any) -> Any:
    """(..., 3) radians -> (..., 3) int64 bins in [0, 72): ``round((deg + 180) / 5) mod 72``."""
    e, np_in = _to_torch(euler, True)
    b = torch.round((torch.rad2deg(e.to(torch.float64)) + 180.0) / ROT_RESOLUTION_DEG).long() % ROT_BINS
    return _out(b, np_in, np.int64)


def bins_to_euler(bins: Any) -> Any:
    """(..., 3) int bins -> (..., 3) radians at the bin centres, in [-pi, pi)."""
    b, np_in = _to_torch(bins)
    e = torch.deg2rad(b.to(torch.float64) * ROT_RESOLUTION_DEG - 180.0)
    return _out(e, np_in)


def quat_to_bins(quat: Any) -> Any:
    """(..., 4) wxyz -> (..., 3) int64 rotation bins."""
    q, np_in = _to_torch(quat, True)
    return _out(euler_to_bins(quat_to_euler(q)), np_in, np.int64)


def bins_to_quat(bins: Any) -> Any:
    """(..., 3) int64 rotation bins -> (..., 4) wxyz (w >= 0) of the bin centres."""
    b, np_in = _to_torch(bins)
    return _out(euler_to_quat(bins_to_euler(b)), np_in)


def wrap_angle(angle: Any) -> Any:
    """Wrap radians to [-pi, pi)."""
    a, np_in = _to_torch(angle, True)
    return _out(torch.remainder(a + math.pi, 2 * math.pi) - math.pi, np_in)


# --------------------------------------------------------------------------- the 4-part action
@dataclass
class KeyframeAction:
    """A decoded keyframe action (batched or not).

    Attributes:
        pos: (..., 3) TCP position, world frame, metres.
        quat: (..., 4) TCP orientation, wxyz.
        open: (...,) int64, 1 = gripper open.
        ignore_collisions: (...,) int64, 1 = plan without collision avoidance.
    """

    pos: Any
    quat: Any
    open: Any
    ignore_collisions: Any

    @property
    def rot_bins(self) -> Any:
        """(..., 3) int64 rotation bins of ``quat``."""
        return quat_to_bins(self.quat)

    def to_dict(self) -> dict[str, Any]:
        """The schema arrays keyed by ``keys.ACTION_*`` (what ``samples.h5`` stores)."""
        return encode_action(self.pos, self.quat, self.open, self.ignore_collisions)

    def numpy(self) -> KeyframeAction:
        """The same action with every field as a numpy array."""

        def cv(x: Any) -> np.ndarray:
            return x.detach().cpu().numpy() if isinstance(x, torch.Tensor) else np.asarray(x)

        return KeyframeAction(cv(self.pos), cv(self.quat), cv(self.open), cv(self.ignore_collisions))

    def __getitem__(self, i: int) -> KeyframeAction:
        return KeyframeAction(self.pos[i], self.quat[i], self.open[i], self.ignore_collisions[i])


def encode_action(pos: Any, quat: Any, open_: Any, ignore_collisions: Any) -> dict[str, Any]:
    """Encode one or many keyframe actions into the dataset arrays.

    Args:
        pos: (..., 3) metres. quat: (..., 4) wxyz. open_: (...,) 0/1 (bool or int).
        ignore_collisions: (...,) 0/1.
    Returns:
        ``{ACTION_POS: (..., 3) float32, ACTION_QUAT: (..., 4) float32 (unit, w >= 0),
        ACTION_ROT_BINS: (..., 3) int64, ACTION_OPEN: (...,) int64,
        ACTION_IGNORE_COLLISIONS: (...,) int64}`` in the input's array type.
    """
    q, np_in = _to_torch(quat, True)
    p, _ = _to_torch(pos, True)
    o, _ = _to_torch(open_)
    c, _ = _to_torch(ignore_collisions)
    qn = quat_normalize(q)
    out = {
        keys.ACTION_POS: p.to(torch.float32),
        keys.ACTION_QUAT: qn.to(torch.float32),
        keys.ACTION_ROT_BINS: quat_to_bins(qn),
        keys.ACTION_OPEN: o.round().long() if o.is_floating_point() else o.long(),
        keys.ACTION_IGNORE_COLLISIONS: c.round().long() if c.is_floating_point() else c.long(),
    }
    if np_in:
        return {k: v.cpu().numpy() for k, v in out.items()}
    return out


def decode_action(pos: Any, rot_bins: Any, open_: Any, ignore_collisions: Any) -> KeyframeAction:
    """Action from a position, rotation bins and the two flags. Shapes as in :func:`encode_action`."""
    q = bins_to_quat(rot_bins)
    if isinstance(q, torch.Tensor):
        q = q.to(torch.float32)
    else:
        q = q.astype(np.float32)
    return KeyframeAction(pos=pos, quat=q, open=open_, ignore_collisions=ignore_collisions)


def decode_logits(
    trans: torch.Tensor, rot_logits: torch.Tensor, open_logits: torch.Tensor, collide_logits: torch.Tensor
) -> KeyframeAction:
    """Decode the policy head's outputs by argmax.

    Args:
        trans: (B, 3) world-frame position. rot_logits: (B, 3, 72). open_logits: (B, 2).
        collide_logits: (B, 2).
    Returns:
        A batched :class:`KeyframeAction` of torch tensors on the inputs' device.
    """
    if rot_logits.shape[-2:] != (3, ROT_BINS):
        raise ValueError(f"rot_logits must end in (3, {ROT_BINS}), got {tuple(rot_logits.shape)}")
    bins = rot_logits.argmax(-1)
    return decode_action(trans, bins, open_logits.argmax(-1), collide_logits.argmax(-1))


def rotate_action_yaw(
    pos: torch.Tensor, quat: torch.Tensor, yaw: torch.Tensor, centre: torch.Tensor, shift: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Apply the rigid map ``x -> Rz(yaw) (x - centre) + centre + shift`` to a pose.

    Args:
        pos: (B, 3). quat: (B, 4) wxyz. yaw: (B,) radians. centre: (B, 3) or (3,).
        shift: (B, 3).
    Returns:
        (pos' (B, 3), quat' (B, 4) wxyz with w >= 0).
    """
    c, s = torch.cos(yaw), torch.sin(yaw)
    rel = pos - centre
    x = c * rel[:, 0] - s * rel[:, 1]
    y = s * rel[:, 0] + c * rel[:, 1]
    new_pos = torch.stack([x, y, rel[:, 2]], -1) + centre + shift
    z_axis = torch.zeros_like(pos)
    z_axis[:, 2] = 1
    qz = quat_from_axis_angle(z_axis, yaw)
    new_quat = quat_normalize(quat_multiply(qz, quat))
    return new_pos, new_quat
