"""``python -m reachlab``: the ``reachlab`` command."""

from reachlab.cli import app

app(prog_name="reachlab")
