"""HTTP health check for containers: ``python -m windfarm_apc.base.healthcheck URL``.

Exits 0 when URL answers 2xx within the timeout, 1 otherwise (with the reason on stderr).
Used by the compose file for the services that serve HTTP (TSO API, web viewer).
"""

from __future__ import annotations

import argparse
import sys
import urllib.error
import urllib.request


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m windfarm_apc.base.healthcheck",
                                     description=__doc__.splitlines()[0])
    parser.add_argument("url", help="http://host:port/path to fetch")
    parser.add_argument("--timeout-s", type=float, default=3.0, help="give up after this long")
    args = parser.parse_args(argv)
    if not args.url.startswith(("http://", "https://")):
        parser.error(f"url must start with http:// or https://, got {args.url!r}")
    try:
        with urllib.request.urlopen(args.url, timeout=args.timeout_s) as response:
            status = response.status
    except (urllib.error.URLError, OSError) as error:
        print(f"healthcheck: {args.url}: {error}", file=sys.stderr)
        return 1
    if not 200 <= status < 300:
        print(f"healthcheck: {args.url}: HTTP {status}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
