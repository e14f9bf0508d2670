"""OpenCR board with the TurtleBot3 ROS 2 firmware.

drivers/opencr/control_table.py: its control table; drivers/opencr/driver.py: OpenCRDriver.
"""
