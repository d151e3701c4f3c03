"""What droneswarm can tell every vehicle at once: the action an interrupted flight ends
with (`fly.on_exit`, `droneswarm fly --on-exit`, `Swarm.command_all`).

A leaf module (no imports), so the CLI can offer the choices without loading the stack.
"""

from __future__ import annotations

ON_EXIT_CHOICES = ("hold", "rtl", "land", "none")
