"""TakeUmbrellaOutOfStand-v1: grasp the handle from above and lift the umbrella straight out.

Keyframes: 0.12 m above the grasp (screw: a straight line keeps the hand above the
handle, which a joint-space path from the rest pose can sweep into); down until the
finger pads cover the top of the handle (screw); close; straight up until the
umbrella's bottom clears the rim by 0.06 m (screw).
"""

from maniskill_tasks.planner import Solver, down_pose

GRASP_BELOW_TOP = 0.025  # TCP below the handle's top: the pads hold its upper part, the palm stays clear
APPROACH = 0.12  # pre-grasp height above the grasp (m)
CLEARANCE = 0.06  # the umbrella's bottom ends this far above the rim (m)

ENV_ID = "TakeUmbrellaOutOfStand-v1"


def solve(env, solver: Solver) -> None:
    e = env.unwrapped
    top = e.handle_pose().p[0].cpu().numpy()
    grasp = down_pose(top - [0, 0, GRASP_BELOW_TOP])
    solver.screw(down_pose(grasp.p + [0, 0, APPROACH]))
    solver.screw(grasp)
    solver.close_gripper()
    rise = e.cfg.stand_height + CLEARANCE - float(e.umbrella_bottom_height()[0])
    solver.screw(down_pose(grasp.p + [0, 0, rise]))
