"""The paper's eight household RLBench tasks (Tables 1 and 2), built procedurally.

``maniskill_tasks`` imports every module here and registers those that define ``ENV_ID``.

Each task's ``WORKSPACE_BOUNDS`` (the crop its datasets record and its policies see) is fitted
to the task: the planner's keyframes of 100 demos, +-0.12 m in x and y, from just above the
table top (the table dropped) to 0.15 m above the highest keyframe. With the default 1 m box
over the table, about 8 of a policy's 1,024 points lay within 5 cm of PhoneOnBase's grasp; with
the fitted one, 84 (median of 10 scenes; docs/results.md, "The household tasks").
``tests/maniskill_tasks/test_tasks.py`` checks that every solution's keyframes lie inside.
"""
