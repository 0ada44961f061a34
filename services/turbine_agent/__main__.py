"""``python -m services.turbine_agent``: see ``services.turbine_agent.node``."""

import sys

from services.turbine_agent.node import main

sys.exit(main())
