import sys

from services.telemetry.node import main

if __name__ == "__main__":
    sys.exit(main())
