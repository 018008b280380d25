"""`python -m lap_planner` is the `lap-planner` command."""

import sys

from lap_planner.cli import main

sys.exit(main())
