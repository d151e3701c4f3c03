"""`python -m droneswarm.cli ...` runs the `droneswarm` command."""

import sys

from droneswarm.cli import main

sys.exit(main())
