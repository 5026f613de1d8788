"""Helpers the commands of ``sgr``, ``demos`` and ``eval`` share, with nothing of the policies:
interruption and scratch files (:mod:`~sgr.utils.interrupt`), run directories and locks
(:mod:`~sgr.utils.paths`), worker processes and their threads (:mod:`~sgr.utils.workers`,
:mod:`~sgr.utils.threads`), run identity (:mod:`~sgr.utils.identity`), devices and DDP
(:mod:`~sgr.utils.distributed`), one-line errors and argparse types (:mod:`~sgr.utils.cli`),
configuration checks (:mod:`~sgr.utils.checks`) and weights-only loading (:mod:`~sgr.utils.safe_load`).
"""
