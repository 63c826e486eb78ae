"""World server process: pymunk physics, sensing and the lock-step clock."""
