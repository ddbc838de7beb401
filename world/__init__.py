"""The radio: relays each agent's messages to the agents in range, with delay and loss."""
