"""Zenoh plumbing for the swarm processes: config, sessions, presence, mailboxes, the router.

This is the only part of `swarm` that imports zenoh; only the processes (world server,
robot agents, router, recorder, launcher) import it, never `swarm/__init__.py`.

Facts it relies on: a session must always be closed, even on
SIGINT/SIGTERM, or the process can hang at exit; multicast scouting is off and every
process connects to explicit endpoints; peers must listen to gossip-connect to each other;
liveliness subscribers need `history=True`; anything that must arrive uses
`CongestionControl.BLOCK`.
"""
