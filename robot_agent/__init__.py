"""Robot agent process: one robot, its own maps, talking only over Zenoh."""
