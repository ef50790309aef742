"""``python -m sitl.autopilot``: see `sitl.autopilot.cli`."""

import sys

from sard.logs import configure_logging
from sitl.autopilot.cli import main

configure_logging("info", stream=sys.stderr)
raise SystemExit(main())
