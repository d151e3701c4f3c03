"""`python -m sitl` = droneswarm-sitl."""

import sys

from sitl.cli import main

sys.exit(main())
