"""Running a swarm on several machines: the inventory, the command lines, the SSH launcher."""
