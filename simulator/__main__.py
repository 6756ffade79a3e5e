"""``python -m simulator``: the physics process."""

import sys

from simulator.app import main

sys.exit(main())
