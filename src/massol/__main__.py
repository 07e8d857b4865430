"""``python -m massol``."""

import sys

from massol.cli.main import main

sys.exit(main())
