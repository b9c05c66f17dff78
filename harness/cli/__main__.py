"""``python -m harness.cli`` is ``bench``."""

import sys

from harness.cli import main

sys.exit(main())
