"""HTTP probe for containers: one check, or wait-then-run.

    python deploy/probe.py URL                       exit 0 if GET URL answers 2xx, else 1
    python deploy/probe.py --wait 600 URL -- CMD...  poll URL until 2xx (at most 600 s),
                                                      then replace this process with CMD

The first form is the images' HEALTHCHECK (on the live endpoint `/healthz`); the second
makes the compose evaluation start only once the server answers its ready endpoint
`/readyz`. Standard library only, so that it starts fast and needs nothing beyond Python.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
import urllib.error
import urllib.request
from collections.abc import Sequence


def check(url: str, timeout_s: float) -> tuple[bool, str]:
    """GET `url` once; (True, status) on a 2xx answer, (False, why) otherwise."""
    try:
        with urllib.request.urlopen(url, timeout=timeout_s) as resp:
            return 200 <= resp.status < 300, f"HTTP {resp.status}"
    except urllib.error.HTTPError as exc:
        return False, f"HTTP {exc.code}"
    except (urllib.error.URLError, OSError) as exc:
        return False, str(getattr(exc, "reason", exc))


def wait(url: str, deadline_s: float, interval_s: float, timeout_s: float) -> bool:
    """Poll `url` until it answers 2xx or `deadline_s` seconds have passed."""
    start = time.monotonic()
    last = ""
    while True:
        ok, why = check(url, timeout_s)
        if ok:
            print(f"probe: {url} ready after {time.monotonic() - start:.1f} s", file=sys.stderr)
            return True
        if why != last:
            print(f"probe: waiting for {url} ({why})", file=sys.stderr)
            last = why
        if time.monotonic() - start + interval_s > deadline_s:
            print(f"probe: {url} not ready after {deadline_s:.0f} s (last: {why})",
                  file=sys.stderr)
            return False
        time.sleep(interval_s)


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    command: list[str] = []
    if "--" in argv:
        cut = argv.index("--")
        argv, command = argv[:cut], argv[cut + 1:]
    parser = argparse.ArgumentParser(prog="probe.py", description=__doc__.split("\n\n")[0])
    parser.add_argument("url", help="http://host:port/path to GET")
    parser.add_argument("--wait", type=float, metavar="SECONDS",
                        help="poll until the URL answers 2xx, for at most this long")
    parser.add_argument("--interval", type=float, default=1.0, help="seconds between polls")
    parser.add_argument("--timeout", type=float, default=3.0, help="seconds per request")
    args = parser.parse_args(argv)
    if command and args.wait is None:
        parser.error("a command after `--` needs --wait SECONDS")
    if args.wait is None:
        ok, why = check(args.url, args.timeout)
        if not ok:
            print(f"probe: {args.url}: {why}", file=sys.stderr)
        return 0 if ok else 1
    if not wait(args.url, args.wait, args.interval, args.timeout):
        return 1
    if command:
        sys.stdout.flush()
        os.execvp(command[0], command)
    return 0


if __name__ == "__main__":
    sys.exit(main())
