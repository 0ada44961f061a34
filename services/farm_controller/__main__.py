"""``python -m windfarm_apc_services.farm_controller``: see ``windfarm_apc_services.farm_controller.node``."""

import sys

from windfarm_apc_services.farm_controller.node import main

sys.exit(main())
