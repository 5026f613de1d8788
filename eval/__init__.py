"""Closed-loop evaluation: joins ``sgr``, ``maniskill_tasks`` and ``demos``.

:mod:`~eval.rollout` (predicted keyframe -> motion planner -> next observation),
:mod:`~eval.protocol` (the paper's protocol: demos, datasets, training, checkpoint selection,
final scores; ``python -m eval.protocol``),
:mod:`~eval.leaderboard`, :mod:`~eval.paper`, :mod:`~eval.bench` (worker scaling).
"""
