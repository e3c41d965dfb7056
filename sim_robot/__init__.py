"""The simulated Nomad 200 (robot.py; sim-robot: server.py) and the radio-link emulator (link.py)."""
