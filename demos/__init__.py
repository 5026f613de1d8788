"""Demonstrations and datasets: joins ``maniskill_tasks`` (tasks, planner) and ``sgr`` (the dataset
layout of :mod:`sgr.data.keys`); imports nothing of ``eval``.

:mod:`~demos.solutions` (one motion-planning solution per task, discovered), :mod:`~demos.generate`
(recorded demos, ManiSkill's trajectory format), :mod:`~demos.keyframes`, :mod:`~demos.observations`
(ManiSkill observations -> dataset arrays), :mod:`~demos.build_dataset` (keyframe datasets),
:mod:`~demos.replay`, :mod:`~demos.inspect`, :mod:`~demos.video`.

Add a solution: one file ``demos/solutions/<task>.py`` defining ``ENV_ID`` and
``solve(env, solver)`` (hinged-leaf tasks call :func:`demos.solutions.hinged.open_hinged`).
"""
