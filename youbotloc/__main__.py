"""``python -m youbotloc`` is the ``youbotloc`` command."""

from youbotloc.cli import run

run()
