"""`python -m ecu` is the same as the `ecu` console script."""

import sys

from ecu.cli import main

sys.exit(main())
