"""`python -m lab` is `particle-lab`."""

import sys

from .cli import main

sys.exit(main())
