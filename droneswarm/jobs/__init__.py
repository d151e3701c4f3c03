"""Jobs: whole runs built on the Swarm handle (fly: survey, merge, revisit; replay)."""
