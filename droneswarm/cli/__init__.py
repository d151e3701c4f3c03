"""The `droneswarm` command: argument wiring, the live display and the summary tables.

Everything a command does is a library call (droneswarm.jobs, droneswarm.logs, ...); this
package only turns arguments into requests and results into text. `main` is the entry
point of the console script.
"""

from droneswarm.cli.main import main

__all__ = ["main"]
