"""``python -m massol.cli``."""

import sys

from massol.cli.main import main

sys.exit(main())
