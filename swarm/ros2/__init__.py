"""ROS 2 without ROS 2: a run's robots as ROS 2 nodes over rmw_zenoh, and runs as rosbag2.

`rmw` holds rmw_zenoh's formats (keys, attachment, liveliness tokens, QoS, type hashes),
`msgs` the conversions to ROS 2 messages in CDR, `translate` the run's wire messages as ROS 2
topics, `bridge` the process that publishes them and `rosbag` the export of a log.
"""
