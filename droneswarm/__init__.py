"""droneswarm: a drone-swarm MAVLink integration stack.

Per-drone async adapters read MAVLink telemetry and AprilTag detections; a swarm
supervisor fuses landmarks and targets, merges the drones' pose graphs, plans missions
that go back to the drones, and records MCAP flight logs that replay deterministically.
"""

__version__ = "0.1.0"
