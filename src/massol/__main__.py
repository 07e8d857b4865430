"""``python -m massol``."""

import sys

from massol.cli.entry import main

sys.exit(main())
