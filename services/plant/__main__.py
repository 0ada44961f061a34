"""``python -m windfarm_apc_services.plant``: see ``windfarm_apc_services.plant.node``."""

import sys

from windfarm_apc_services.plant.node import main

sys.exit(main())
