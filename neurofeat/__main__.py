"""``python -m neurofeat ...`` (and ``torchrun -m neurofeat train ...``) run the command line."""

import sys

from neurofeat.app.cli import main

sys.exit(main())
