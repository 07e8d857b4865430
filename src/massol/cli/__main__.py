"""``python -m massol.cli``."""

import sys

from massol.cli.entry import main

sys.exit(main())
