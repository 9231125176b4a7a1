"""``python -m fieldplan``: the command line."""

from .cli import run

run()
