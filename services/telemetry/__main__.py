import sys

from windfarm_apc_services.telemetry.node import main

if __name__ == "__main__":
    sys.exit(main())
