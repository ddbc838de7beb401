"""``python -m target --run-dir DIR`` (started by ``swarm run``)."""

from target.process import main
from swarm.node import exit_process

exit_process(main())
