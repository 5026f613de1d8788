"""``python -m eval.protocol``."""

from eval.protocol.cli import cli

cli()
