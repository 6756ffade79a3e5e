"""``python -m autopilot``: the autopilot process."""

import sys

from autopilot.app import main

sys.exit(main())
