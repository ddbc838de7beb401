"""``python -m agent --run-dir DIR --id I`` (started by ``swarm run``)."""

from agent.process import main
from swarm.node import exit_process

exit_process(main())
