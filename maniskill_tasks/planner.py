"""A motion-planning solver for the SGR tasks that logs every keyframe it plans to.

Built on ManiSkill's ``PandaArmMotionPlanningSolver`` (mplib screw motions and
RRTConnect). Each call that moves the arm or the gripper appends a ``Keyframe``: the
exact target TCP pose, the gripper state after the call, whether the move ignored
collisions (a screw move), and the env step at which it finished. The demo pipeline
keeps these targets as the dataset's keyframe actions.
"""

from __future__ import annotations

import contextlib
import io
import time
from dataclasses import asdict, dataclass

import numpy as np
import sapien


class PlanningFailed(RuntimeError):
    """mplib found no path to a keyframe (the episode is a failure, not a crash)."""


@dataclass
class Keyframe:
    step: int
    """env steps elapsed when the move finished"""
    pos: list[float]
    """target TCP position, world frame (m)"""
    quat: list[float]
    """target TCP orientation, wxyz"""
    gripper_open: int
    """1 when the gripper is open after the move"""
    ignore_collisions: int
    """1 for a screw move (no collision checking), 0 for RRTConnect"""


SCREW_NUDGE = 0.001
"""m: how much higher ``Solver.screw`` retries a target mplib's screw planner refused"""
SCREW_MAX_ITERS = 300
"""joint steps (0.1 rad each) mplib's screw planner may take before the move fails. Its loop ends
only at the target, so a target out of reach never returns; the solutions' longest screw move
took 28 (3 seeds of every task)"""
SCREW_MAX_SECONDS = 10.0
"""wall-clock seconds one screw plan may take (a guard beside the step count)"""
MAX_MOVE_STEPS = 600
"""env steps one planned move may run (30 s at the 20 Hz control rate); the solutions' longest
took 75. A longer plan fails before the arm moves."""

# TCP pointing straight down, fingers closing along world y
DOWN = sapien.Pose(q=[0.0, 1.0, 0.0, 0.0])


def down_pose(p, yaw: float = 0.0) -> sapien.Pose:
    """TCP pose at ``p`` pointing down, rotated by ``yaw`` about the world z axis."""
    rot = sapien.Pose(q=[np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)])
    return sapien.Pose(p=np.asarray(p, dtype=np.float64), q=(rot * DOWN).q)


class Solver:
    """Reusable planner: build it once per env, call ``begin()`` after every reset.

    Moves raise ``PlanningFailed`` when mplib finds no path.
    """

    def __init__(self, env, joint_vel_limits: float = 0.9, joint_acc_limits: float = 0.9):
        # imported here: mplib is only needed where a planner is built, not by every `import maniskill_tasks`
        from mani_skill.examples.motionplanning.panda.motionplanner import PandaArmMotionPlanningSolver

        base = env.unwrapped
        self.mp = PandaArmMotionPlanningSolver(
            env,
            debug=False,
            vis=False,
            base_pose=base.agent.robot.pose,
            visualize_target_grasp_pose=False,
            print_env_info=False,
            joint_vel_limits=joint_vel_limits,
            joint_acc_limits=joint_acc_limits,
        )
        self.env = env
        self.keyframes: list[Keyframe] = []
        self.last = None

    def begin(self) -> None:
        """Start a new episode (after ``env.reset``)."""
        self.mp.elapsed_steps = 0
        self.mp.gripper_state = self.mp.OPEN
        self.mp.clear_collisions()
        self.keyframes = []
        self.last = None

    @property
    def gripper_open(self) -> int:
        return int(self.mp.gripper_state == self.mp.OPEN)

    def _log(self, pose: sapien.Pose, ignore_collisions: bool) -> None:
        self.keyframes.append(
            Keyframe(
                self.mp.elapsed_steps,
                [float(x) for x in pose.p],
                [float(x) for x in pose.q],
                self.gripper_open,
                int(ignore_collisions),
            )
        )

    def _run(self, plan, pose, ignore_collisions: bool):
        """Follow a dry-run ``plan`` (mplib's result dict, or -1 for no path) to ``pose``."""
        kind = "screw" if ignore_collisions else "RRTConnect"
        if isinstance(plan, int) and plan == -1:
            raise PlanningFailed(f"no {kind} path to p={np.round(pose.p, 3).tolist()}")
        steps = int(plan["position"].shape[0])
        if steps > MAX_MOVE_STEPS:
            raise PlanningFailed(
                f"the {kind} path to p={np.round(pose.p, 3).tolist()} takes {steps} steps, more than "
                f"MAX_MOVE_STEPS={MAX_MOVE_STEPS}"
            )
        res = self.mp.follow_path(plan)
        self.last = res
        self._log(pose, ignore_collisions)
        return res

    def screw(self, pose: sapien.Pose):
        """Straight-line (screw) move to ``pose``; no collision checking.

        Retried once with the target ``SCREW_NUDGE`` higher: mplib 0.1.1's screw planner
        reports failure when the last sliver of its path is below its 1e-4 stall
        threshold, which the same target repeats and a target a hair away avoids. Each plan
        is bounded (``SCREW_MAX_ITERS``, ``SCREW_MAX_SECONDS``): past either it fails."""
        with contextlib.redirect_stdout(io.StringIO()), _bounded_screw(self.mp.planner, pose):
            plan = self.mp.move_to_pose_with_screw(pose, dry_run=True)
            if isinstance(plan, int) and plan == -1:
                pose = sapien.Pose(p=pose.p + [0, 0, SCREW_NUDGE], q=pose.q)
                plan = self.mp.move_to_pose_with_screw(pose, dry_run=True)
        return self._run(plan, pose, True)

    def rrt(self, pose: sapien.Pose, obstacles: np.ndarray | None = None, radius: float = 0.01):
        """RRTConnect move to ``pose`` avoiding collisions with the robot itself and, when given,
        the points ``obstacles`` ``(P, 3)`` (world frame; an octree of ``radius`` m cells, for
        this move only)."""
        if obstacles is None:
            with contextlib.redirect_stdout(io.StringIO()), _ik_once(self.mp.planner):
                plan = self.mp.move_to_pose_with_RRTConnect(pose, dry_run=True)
            return self._run(plan, pose, False)
        mp = self.mp
        mp.all_collision_pts, mp.use_point_cloud = obstacles, True  # as its add_collision_pts, with our radius
        mp.planner.update_point_cloud(obstacles, radius=radius)
        # mplib 0.1.1's IK checks collisions with the world's flag as the last plan left it: set it for
        # this plan (so IK rejects goals in the points) and clear it after (so later plans ignore them)
        mp.planner.planning_world.set_use_point_cloud(True)
        try:
            with contextlib.redirect_stdout(io.StringIO()), _ik_once(mp.planner):
                plan = mp.move_to_pose_with_RRTConnect(pose, dry_run=True)
        finally:
            mp.clear_collisions()
            mp.planner.planning_world.set_use_point_cloud(False)
        return self._run(plan, pose, False)

    def _tcp_pose(self) -> sapien.Pose:
        return self.env.unwrapped.agent.tcp.pose.sp

    def close_gripper(self, t: int = 6):
        self.last = self.mp.close_gripper(t=t)
        pose = self.keyframes[-1] if self.keyframes else None
        self._log(sapien.Pose(pose.pos, pose.quat) if pose else self._tcp_pose(), True)
        return self.last

    def open_gripper(self, t: int = 6):
        self.last = self.mp.open_gripper(t=t)
        pose = self.keyframes[-1] if self.keyframes else None
        self._log(sapien.Pose(pose.pos, pose.quat) if pose else self._tcp_pose(), True)
        return self.last

    def success(self) -> bool:
        """Whether the env reports success after the last move."""
        return bool(self.env.unwrapped.evaluate()["success"][0].item())

    def keyframe_dicts(self) -> list[dict]:
        return [asdict(k) for k in self.keyframes]

    def close(self) -> None:
        self.mp.close()


class _ScrewBudget:
    """mplib's kinematics model as its screw planner sees it, counting the planner's loop (one
    Jacobian per joint step) and ending it with ``PlanningFailed`` past the budget."""

    def __init__(self, model, pose: sapien.Pose):
        self._model, self._pose = model, pose
        self._iters, self._deadline = 0, time.perf_counter() + SCREW_MAX_SECONDS

    def compute_full_jacobian(self, qpos):
        self._iters += 1
        if self._iters > SCREW_MAX_ITERS or time.perf_counter() > self._deadline:
            raise PlanningFailed(
                f"no screw path to p={np.round(self._pose.p, 3).tolist()} within {SCREW_MAX_ITERS} joint steps "
                f"or {SCREW_MAX_SECONDS:.0f} s (out of reach?)"
            )
        return self._model.compute_full_jacobian(qpos)

    def __getattr__(self, name):
        return getattr(self._model, name)


@contextlib.contextmanager
def _bounded_screw(planner, pose: sapien.Pose):
    """While inside, ``planner.plan_screw`` runs under a :class:`_ScrewBudget`."""
    model = planner.pinocchio_model
    planner.pinocchio_model = _ScrewBudget(model, pose)
    try:
        yield
    finally:
        planner.pinocchio_model = model


@contextlib.contextmanager
def _ik_once(planner):
    """While inside, ``planner.plan_qpos_to_pose`` solves its goal's IK once, not twice.

    mplib 0.1.1's ``plan_qpos_to_pose`` runs the same ``IK`` (20 damped-least-squares solves from
    random starts, each checked for collisions) twice in a row and plans to the second's
    solutions: about 9 ms of a 100 ms move here. The first call is answered by drawing its 20
    random starts (``get_random_configuration``, the model's random stream), so that the second
    draws what it always drew: the same goals, the same path. (Where the first would have found no
    solution and the second one, the move now runs instead of failing.) Other mplib versions
    plan untouched."""
    import mplib

    if getattr(mplib, "__version__", None) != "0.1.1":
        yield
        return
    solve, calls = planner.IK, 0

    def ik(goal_pose, start_qpos, mask=None, n_init_qpos=20, threshold=1e-3):
        nonlocal calls
        calls += 1
        if calls == 1:
            for _ in range(n_init_qpos):
                planner.pinocchio_model.get_random_configuration()
            return "Success", []
        return solve(goal_pose, start_qpos, mask, n_init_qpos, threshold)

    planner.IK = ik
    try:
        yield
    finally:
        del planner.IK
