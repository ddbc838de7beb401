"""``python -m world --run-dir DIR`` (started by ``swarm run``)."""

from world.process import main
from swarm.node import exit_process

exit_process(main())
