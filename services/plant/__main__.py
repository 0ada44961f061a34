"""``python -m services.plant``: see ``services.plant.node``."""

import sys

from services.plant.node import main

sys.exit(main())
