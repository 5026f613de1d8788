"""``python -m eval.curve``."""

from eval.curve.cli import cli

cli()
