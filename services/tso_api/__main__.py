"""``python -m services.tso_api``: see :mod:`services.tso_api.node`."""

import sys

from services.tso_api.node import main

sys.exit(main())
