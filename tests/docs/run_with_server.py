"""Runs a command against a fresh ar3l-reward-server: starts the server on a free loopback port
with a temporary database, runs the command with every "{address}" replaced by host:port,
stops the server with SIGTERM and exits with the command's status (1 if the server failed).

    run_with_server.py --server PATH/ar3l-reward-server [--env NAME=VALUE ...] -- CMD ARGS...
"""
import argparse
import os
import subprocess
import sys
import tempfile

# The server launcher shared with the Python tests' fixtures (tests/python/conftest.py).
sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "support"))
from reward_server_process import RewardServerProcess, ServerStartError  # noqa: E402


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("--server", required=True)
    parser.add_argument("--env", action="append", default=[], help="NAME=VALUE for the command")
    parser.add_argument("--timeout", type=float, default=300.0)
    parser.add_argument("command", nargs=argparse.REMAINDER)
    args = parser.parse_args()
    command = args.command[1:] if args.command[:1] == ["--"] else args.command
    if not command:
        parser.error("no command")
    with tempfile.TemporaryDirectory(prefix="ar3l-docs-") as tmp:
        server = RewardServerProcess(args.server, tmp, db_name="docs.db", start_timeout_s=60,
                                     stop_timeout_s=30)
        try:
            try:
                address = server.start().address
            except ServerStartError:
                print("run_with_server: the server did not start", file=sys.stderr)
                return 1
            env = dict(os.environ)
            for item in args.env:
                name, _, value = item.partition("=")
                env[name] = value
            result = subprocess.run([part.replace("{address}", address) for part in command],
                                    env=env, timeout=args.timeout)
        finally:
            code = server.stop()
        if code != 0:
            print(f"run_with_server: the server exited with {code}", file=sys.stderr)
            return 1
        return result.returncode


if __name__ == "__main__":
    sys.exit(main())
