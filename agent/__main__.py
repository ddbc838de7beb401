"""``python -m agent --run-dir DIR --id I`` (started by ``swarm run``)."""

import sys

from agent.process import main

sys.exit(main())
