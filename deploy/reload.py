"""Load a new model version into one running server: POST /models/NAME/reload.

    python deploy/reload.py NAME                  the server in this container
    python deploy/reload.py NAME --server URL     another one

The server rescans models/NAME/, loads, warms and verifies new or changed versions
before they take traffic, and keeps serving the old ones if a checkpoint is rejected.
The control token is read from $VGIGA_CONTROL_TOKEN (the same variable the server reads,
so inside a server container nothing needs to be passed). Exit 0 when every version
loaded, 1 otherwise, with the server's reason. Standard library only.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import urllib.error
import urllib.parse
import urllib.request
from collections.abc import Sequence


def reload(server: str, name: str, token: str, timeout_s: float) -> tuple[int, dict]:
    """POST the reload; (HTTP status, JSON body)."""
    url = f"{server.rstrip('/')}/models/{urllib.parse.quote(name, safe='')}/reload"
    req = urllib.request.Request(url, method="POST", data=b"",
                                 headers={"Authorization": f"Bearer {token}"})
    try:
        with urllib.request.urlopen(req, timeout=timeout_s) as resp:
            return resp.status, json.loads(resp.read() or b"{}")
    except urllib.error.HTTPError as exc:
        body = exc.read()
        try:
            return exc.code, json.loads(body)
        except ValueError:
            return exc.code, {"error": {"message": body.decode(errors="replace")}}


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="reload.py", description=__doc__.split("\n\n")[0])
    parser.add_argument("name", help="model name (a folder of the model repository)")
    port = os.environ.get("VGIGA_HTTP_PORT") or "8000"
    parser.add_argument("--server", default=f"http://127.0.0.1:{port}",
                        help="server base URL (default: this container's, $VGIGA_HTTP_PORT)")
    parser.add_argument("--token-env", default="VGIGA_CONTROL_TOKEN",
                        help="environment variable that holds the control token")
    parser.add_argument("--timeout", type=float, default=300.0,
                        help="seconds to wait (loading and warming a checkpoint takes a while)")
    args = parser.parse_args(argv)
    token = os.environ.get(args.token_env, "")
    if not token:
        parser.error(f"${args.token_env} is empty: set the server's control token there")
    try:
        status, body = reload(args.server, args.name, token, args.timeout)
    except (urllib.error.URLError, OSError) as exc:
        print(f"reload: cannot reach {args.server}: {getattr(exc, 'reason', exc)}",
              file=sys.stderr)
        return 1
    for change in body.get("changes", []):
        reason = f" ({change['reason']})" if change.get("reason") else ""
        print(f"{args.name} version {change['version']}: {change['status']}{reason}")
    if status != 200:
        message = body.get("error", {}).get("message", "")
        print(f"reload: HTTP {status}: {message}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
