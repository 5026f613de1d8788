"""``KeyframeActionWrapper``: any ManiSkill Panda env with a keyframe as its action.

A keyframe policy (PerAct, RVT, SGR) predicts the next gripper pose and lets a motion
planner reach it. This wrapper is that loop's environment side, for our tasks and for
ManiSkill's own (``PickCube-v1``, ``StackCube-v1``, ...) alike::

    env = KeyframeActionWrapper(gym.make("PickCube-v1", obs_mode="rgb+depth", control_mode="pd_joint_pos"))
    obs, info = env.reset(seed=0)
    obs, reward, terminated, truncated, info = env.step(keyframe)   # one planned move

The action is a 9-vector ``xyz (3) | quat wxyz (4) | gripper open 1/0 (1) |
ignore-collisions 1/0 (1)`` (the flags read as >= 0.5): the TCP's target pose in the world frame (default) or the
robot base's (``frame="base"``). ``step`` plans with mplib through ManiSkill's Panda motion
planner: a straight screw move when the action ignores collisions, RRTConnect (avoiding the
robot's own links) otherwise; then it opens or closes the gripper. The plan runs blind (no
sensor is rendered while the arm moves, :class:`~maniskill_tasks.wrappers.RenderOnDemand`)
and only the observation ``step`` returns is rendered. A pose the planner cannot reach (farther than
``REACH`` from the shoulder, or no path within the planner's budgets, ``maniskill_tasks.planner``),
a non-finite action or a flag outside [0, 1] does not raise: ``info["plan_failed"]`` says why (``None`` when the
move ran) and the episode ends (``terminated``). ``reward`` is 1.0 on success, else 0.0;
``terminated`` is success or a failed plan; ``truncated`` comes after ``max_keyframes``
steps when one is given. ``info`` also carries the env's own ``evaluate()`` values as
Python scalars.

Obstacles (``obstacles=``): with ``"robot"`` (the default, as the rollout has always
planned) RRTConnect avoids the robot's own links only. With ``"scene"`` it also avoids a point
cloud of the scene (:func:`scene_points`: the collision shapes of every actor and articulated
object but the robot, sampled every ``SCENE_SPACING`` m, inside ``SCENE_REACH`` m of the robot
base, an object the gripper holds left out), which mplib checks the arm against. Screw moves
never check collisions: that is what ignore-collisions asks for.

The half turn (``half_turn=True``, off by default): the Panda's two fingers are alike, so a
target pose and the same pose turned 180 degrees about the TCP's z axis (the approach axis)
are the same grasp, but the second needs the wrist turned half round, often past its joint
limit. With the option, a target the planner finds no path to is tried once more half-turned
(:func:`half_turned`); ``info["half_turned"]`` says whether the move ran that way.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from maniskill_tasks.planner import PlanningFailed, Solver
from maniskill_tasks.wrappers import NON_VISUAL_MODES, RenderOnDemand

ACTION_DIM = 9
"""xyz (3) | quat wxyz (4) | gripper open (1) | ignore collisions (1)"""
FRAMES = ("world", "base")
STAY_POS = 0.005
"""m: a target this close to the TCP (and within STAY_DEG) is not planned to (a plan of
zero length fails in mplib): a gripper-only keyframe"""
STAY_DEG = 3.0
OBSTACLES = ("robot", "scene")
SCENE_SPACING = 0.01
"""m: about one obstacle point per this distance on every surface"""
SCENE_REACH = 1.0
"""m: obstacle points farther than this from the robot base (the floor's far reaches) are dropped"""
MAX_SCENE_POINTS = 200_000
"""points sampled at most on one body's surface (a floor or a wall)"""
SHOULDER_HEIGHT = 0.333
"""m: the Panda's first two joints' axes meet this far above its base"""
REACH = 1.0
"""m: no TCP target farther than this from the shoulder is planned to (the Panda's TCP reaches
0.95 m at most: the farthest of 60,000 random joint configurations); it fails at once"""
BASE_CLEARANCE = (0.2, 0.05)
"""m: obstacle points within this horizontal radius of the robot base and this height above
its foot are dropped: the surface the robot stands on, which its base link touches"""


class KeyframeActionWrapper(gym.Wrapper):
    """See the module docstring. ``env``: a ManiSkill env (one sub-env) made with
    ``control_mode="pd_joint_pos"`` and a Panda robot; ``frame``: ``"world"`` or ``"base"``;
    ``max_keyframes``: steps before ``truncated`` (None: the env's own limit only);
    ``obstacles``: what RRTConnect avoids, ``"robot"`` or ``"scene"``; ``half_turn``: try a target
    without a path once more turned half about the approach axis (module docstring)."""

    def __init__(
        self,
        env: gym.Env,
        frame: str = "world",
        max_keyframes: int | None = None,
        obstacles: str = "robot",
        half_turn: bool = False,
    ):
        super().__init__(env)
        base = env.unwrapped
        if frame not in FRAMES:
            raise ValueError(f"frame={frame!r}: choose 'world' or 'base'")
        if obstacles not in OBSTACLES:
            raise ValueError(f"obstacles={obstacles!r}: choose 'robot' (its own links) or 'scene' (and the scene)")
        mode = getattr(base, "control_mode", None)
        if mode != "pd_joint_pos":
            raise ValueError(
                f"the env runs control_mode={mode!r}; the motion planner drives joint positions: "
                "make it with gym.make(..., control_mode='pd_joint_pos')"
            )
        from mani_skill.agents.robots import Panda

        if not isinstance(base.agent, Panda):
            uid = getattr(base.agent, "uid", type(base.agent).__name__)
            raise ValueError(f"the robot is {uid!r}; the planner is the Panda's (make the env with a Panda robot)")
        if getattr(base, "num_envs", 1) != 1:
            raise ValueError(f"num_envs={base.num_envs}: the planner drives one env; make it with num_envs=1")
        if max_keyframes is not None and max_keyframes < 1:
            raise ValueError(f"max_keyframes={max_keyframes!r}: must be >= 1 (or None)")
        self.frame, self.max_keyframes, self.obstacles = frame, max_keyframes, obstacles
        self.half_turn, self.half_turned = bool(half_turn), False
        self.visual = base._obs_mode not in NON_VISUAL_MODES
        self.stepper = RenderOnDemand(env) if self.visual else env
        self.action_space = gym.spaces.Box(-np.inf, np.inf, (ACTION_DIM,), np.float32)
        self.solver: Solver | None = None
        self.keyframes_taken = 0

    # ------------------------------------------------------------------ gym API
    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[Any, dict]:
        self.stepper.reset(seed=seed, options=options)
        if self.solver is None:  # built once, after the first reset (mplib needs the robot placed)
            self.solver = Solver(self.stepper)
        self.solver.begin()
        self.keyframes_taken = 0
        return self.observe(), self._info(None, None)

    def step(self, action) -> tuple[Any, float, bool, bool, dict]:
        info = self.execute(action)
        success = bool(info.get("success", False))
        truncated = self.max_keyframes is not None and self.keyframes_taken >= self.max_keyframes
        failed = info["plan_failed"] is not None
        return self.observe(), float(success), success or failed, bool(truncated and not success), info

    def execute(self, action) -> dict:
        """``step`` without the observation: plan and run the keyframe, return ``info``. For a
        loop that renders only where it decides (``eval.rollout`` observes at its next decision,
        so the state an episode ends in is never rendered)."""
        if self.solver is None:
            raise RuntimeError("call reset() before step()")
        a = np.asarray(action, dtype=np.float64).reshape(-1)
        if a.shape != (ACTION_DIM,):
            raise ValueError(f"a keyframe action has {ACTION_DIM} numbers (xyz, wxyz, open, ignore), got {a.shape}")
        failed = kind = None
        self.half_turned = False
        try:
            for name, v in (("gripper open", a[7]), ("ignore collisions", a[8])):
                if not (np.isfinite(v) and 0.0 <= v <= 1.0):
                    raise ValueError(f"{name}={v}: expected a flag in [0, 1]")
            try:
                self.move(a[:3], a[3:7], bool(a[7] >= 0.5), bool(a[8] >= 0.5))
            except PlanningFailed:  # a non-finite pose raises FloatingPointError before any plan
                if not self.half_turn:
                    raise
                self.move(a[:3], half_turned(a[3:7]), bool(a[7] >= 0.5), bool(a[8] >= 0.5))
                self.half_turned = True
        except PlanningFailed as e:
            failed, kind = str(e), "PlanningFailed"
        except (ValueError, FloatingPointError, RuntimeError) as e:  # unreachable or non-finite pose
            failed, kind = str(e), type(e).__name__
        self.keyframes_taken += 1
        return self._info(failed, kind)

    # ------------------------------------------------------------------ pieces
    def observe(self) -> Any:
        """The observation of the current state (rendered once for visual observation modes)."""
        return self.stepper.observe() if self.visual else self.env.unwrapped.get_obs()

    def world_pose(self, pos, quat):
        """The target TCP pose in the world frame (``sapien.Pose``) from the action's frame."""
        import sapien

        pos = np.asarray(pos, dtype=np.float64).reshape(3)
        quat = np.asarray(quat, dtype=np.float64).reshape(4)
        norm = float(np.linalg.norm(quat))
        if not (np.isfinite(pos).all() and np.isfinite(quat).all()) or norm < 1e-8:
            raise FloatingPointError(f"non-finite action pos={pos} quat={quat}")
        pose = sapien.Pose(p=pos, q=quat / norm)
        if self.frame == "base":
            pose = self.env.unwrapped.agent.robot.pose.sp * pose
        return pose

    def move(self, pos, quat, gripper_open: bool, ignore_collisions: bool) -> None:
        """Plan to the pose (screw or RRTConnect), then set the gripper; raises
        :class:`~maniskill_tasks.planner.PlanningFailed` when there is no path."""
        pose = self.world_pose(pos, quat)
        base = self.env.unwrapped.agent.robot.pose.sp
        shoulder = base.p + base.to_transformation_matrix()[:3, 2] * SHOULDER_HEIGHT
        far = float(np.linalg.norm(pose.p - shoulder))
        if far > REACH:
            raise PlanningFailed(
                f"p={np.round(pose.p, 3).tolist()} is out of reach: {far:.2f} m from the shoulder (REACH={REACH} m)"
            )
        tcp = self.env.unwrapped.agent.tcp.pose.sp
        turn = 2 * np.degrees(np.arccos(min(1.0, abs(float(np.dot(tcp.q, pose.q))))))
        if np.linalg.norm(tcp.p - pose.p) < STAY_POS and turn < STAY_DEG:
            pass
        elif ignore_collisions:
            self.solver.screw(pose)
        elif self.obstacles == "scene":
            pts = scene_points(self.env.unwrapped, holding=not self.solver.gripper_open)
            self.solver.rrt(pose, obstacles=pts, radius=SCENE_SPACING)
        else:
            self.solver.rrt(pose)
        if int(gripper_open) != self.solver.gripper_open:
            if gripper_open:
                self.solver.open_gripper()
            else:
                self.solver.close_gripper()

    @property
    def gripper_open(self) -> int:
        """1 while the gripper is open (the planner's state)."""
        return self.solver.gripper_open if self.solver is not None else 1

    def _info(self, failed: str | None, kind: str | None) -> dict:
        info = {k: _scalar(v) for k, v in self.env.unwrapped.evaluate().items()}
        info.update(plan_failed=failed, plan_error=kind, keyframes=self.keyframes_taken, half_turned=self.half_turned)
        return info

    def close(self) -> None:
        if self.solver is not None:
            self.solver.close()
        self.env.close()


def half_turned(quat) -> np.ndarray:
    """``quat`` (wxyz) turned 180 degrees about its own z axis, the Panda TCP's approach axis:
    ``quat * (0, 0, 0, 1)``, the same grasp with the fingers swapped."""
    w, x, y, z = np.asarray(quat, dtype=np.float64).reshape(4)
    return np.array([-z, y, -x, w])


def scene_points(base, spacing: float = SCENE_SPACING, reach: float = SCENE_REACH, holding: bool = False) -> np.ndarray:
    """``(P, 3)`` world points on the collision shapes of everything in ``base``'s scene but the
    robot: every actor and every articulation's links, about one point per ``spacing`` m on each
    surface, only those within ``reach`` m of the robot base, and not the surface under the
    base (``BASE_CLEARANCE``). With ``holding`` (the gripper is closed), an actor it grasps
    (``agent.is_grasping``) is left out: it moves with the arm. (Contacts are those of the last
    physics step, stale right after a reset: hence the gripper's state decides.)"""
    import sapien.physx as physx
    import trimesh
    from mani_skill.utils.geometry.trimesh_utils import get_component_mesh

    robot = base.agent.robot
    bodies = []
    for actor in base.scene.actors.values():
        if holding and _holds(base, actor):
            continue
        bodies += [e.find_component_by_type(physx.PhysxRigidBaseComponent) for e in actor._objs]
    for art in base.scene.articulations.values():
        if art is robot or art.name == robot.name:
            continue
        for link in art.links:
            bodies += list(link._objs)
    origin = robot.pose.sp.p
    rng = np.random.default_rng(0)
    chunks = []
    for body in bodies:
        mesh = None if body is None else get_component_mesh(body, to_world_frame=True)
        if mesh is None or mesh.area <= 0:
            continue
        n = int(min(MAX_SCENE_POINTS, max(8, mesh.area / spacing**2)))
        pts, _ = trimesh.sample.sample_surface(mesh, n, seed=int(rng.integers(2**31)))
        near = np.linalg.norm(pts - origin, axis=1) <= reach
        mount = (np.linalg.norm(pts[:, :2] - origin[:2], axis=1) < BASE_CLEARANCE[0]) & (
            pts[:, 2] < origin[2] + BASE_CLEARANCE[1]
        )
        chunks.append(pts[near & ~mount])
    if not chunks:
        return np.zeros((0, 3))
    return np.concatenate(chunks)


def _holds(base, actor) -> bool:
    try:
        return bool(base.agent.is_grasping(actor)[0])
    except Exception:  # an actor that cannot be grasped (no body, the ground)
        return False


def _scalar(v: Any) -> Any:
    """A batched tensor of one sub-env -> a Python scalar (other values unchanged)."""
    import torch

    if isinstance(v, torch.Tensor):
        v = v.detach().cpu().numpy()
    if isinstance(v, np.ndarray) and v.size == 1:
        return v.reshape(()).item()
    return v
