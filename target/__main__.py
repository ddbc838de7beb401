"""``python -m target --run-dir DIR`` (started by ``swarm run``)."""

import sys

from target.process import main

sys.exit(main())
