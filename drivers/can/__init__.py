"""Wheel encoders on a CAN bus: a DBC-defined profile with E2E checks, and an asyncio driver.

    from drivers.can.driver import CanWheelDriver

    driver = CanWheelDriver("socketcand:127.0.0.1:29536:vcan0", on_odometry=print)
    task = asyncio.create_task(driver.run())
    driver.set_velocity(0.1, 0.0)
    ...
    await driver.stop()

The modules: profile.py (the DBC-defined frames and their checks), assembler.py (encoder
pairs, byte-free), bus.py (opening a bus from its spec string), driver.py (CanWheelDriver).
See docs/can.md for the frames (drivers/can/tb3_wheels.dbc) and the spec strings.
"""
