"""``python -m windfarm_apc_services.tso_api``: see :mod:`windfarm_apc_services.tso_api.node`."""

import sys

from windfarm_apc_services.tso_api.node import main

sys.exit(main())
