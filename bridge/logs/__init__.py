"""Robot logs: readers for rosbag2 / ROS 1 bags and CARMEN logs, pose files, and the MCAP recorder."""
