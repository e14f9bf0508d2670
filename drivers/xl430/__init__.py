"""XL430-W250 / XM430-W210 wheel motors driven directly (through a U2D2).

drivers/xl430/control_table.py: the motors' control table; drivers/xl430/driver.py: XL430Driver.
"""
