"""MAVLink side of droneswarm: transport, per-drone adapters, commands, missions, signing."""
