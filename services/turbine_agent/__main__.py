"""``python -m windfarm_apc_services.turbine_agent``: see ``windfarm_apc_services.turbine_agent.node``."""

import sys

from windfarm_apc_services.turbine_agent.node import main

sys.exit(main())
