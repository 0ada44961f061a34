"""``python -m services.farm_controller``: see ``services.farm_controller.node``."""

import sys

from services.farm_controller.node import main

sys.exit(main())
