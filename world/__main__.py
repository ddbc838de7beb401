"""``python -m world --run-dir DIR`` (started by ``swarm run``)."""

import sys

from world.process import main

sys.exit(main())
