"""`python -m swarm` is the `swarm` command (the launcher starts children this way)."""

from swarm.cli import main

main()
