"""``python -m harness.cli`` is ``bench``."""

from harness.cli import entry

entry()
