"""The paper's eight household RLBench tasks (Tables 1 and 2), built procedurally.

``maniskill_tasks`` imports every module here and registers those that define ``ENV_ID``.
"""
