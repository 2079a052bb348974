"""Load a new model version into one running server (the SDK's `Client.reload`).

    python deploy/reload.py NAME                  the server in this container
    python deploy/reload.py NAME --server URL     another one

The server rescans models/NAME/, loads, warms and verifies new or changed versions
before they take traffic, and keeps serving the old ones if a checkpoint is rejected.
The control token is read from $VGIGA_CONTROL_TOKEN, the variable the server reads, so
inside a server container (`docker compose exec`, `kubectl exec`) nothing is passed.
Exit 0 when every version loaded, 1 otherwise, with the server's reason.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence

from vgiga_client import Client, errors


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="reload.py", description=__doc__.split("\n\n")[0])
    parser.add_argument("name", help="model name (a folder of the model repository)")
    port = os.environ.get("VGIGA_HTTP_PORT") or "8000"
    parser.add_argument("--server", default=f"http://127.0.0.1:{port}",
                        help="server URL, REST or grpc:// (default: this container's)")
    parser.add_argument("--token-env", default="VGIGA_CONTROL_TOKEN",
                        help="environment variable that holds the control token")
    parser.add_argument("--timeout", type=float, default=300.0,
                        help="seconds to wait (loading and warming a checkpoint takes a while)")
    args = parser.parse_args(argv)
    token = os.environ.get(args.token_env, "")
    if not token:
        parser.error(f"${args.token_env} is empty: set the server's control token there")
    try:
        with Client(args.server, timeout=args.timeout, token=token) as client:
            result = client.reload(args.name)
    except errors.VgigaError as exc:
        print(f"reload: {args.server}: {exc}", file=sys.stderr)
        return 1
    for change in result.changes:
        reason = f" ({change.reason})" if change.reason else ""
        print(f"{args.name} version {change.version}: {change.status}{reason}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
