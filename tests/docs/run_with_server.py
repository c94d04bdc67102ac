"""Runs a command against a fresh ar3l-reward-server: starts the server on a free loopback port
with a temporary database, runs the command with every "{address}" replaced by host:port,
stops the server with SIGTERM and exits with the command's status (1 if the server failed).

    run_with_server.py --server PATH/ar3l-reward-server [--env NAME=VALUE ...] -- CMD ARGS...
"""
import argparse
import os
import signal
import subprocess
import sys
import tempfile
import time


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
        port_file = os.path.join(tmp, "port")
        server = subprocess.Popen(
            [args.server, "--listen", "127.0.0.1:0", "--port-file", port_file,
             "--db", os.path.join(tmp, "docs.db"), "--metrics-listen", "off"])
        try:
            deadline = time.monotonic() + 60
            while not (os.path.exists(port_file) and open(port_file).read().strip()):
                if server.poll() is not None or time.monotonic() > deadline:
                    print("run_with_server: the server did not start", file=sys.stderr)
                    return 1
                time.sleep(0.05)
            address = "127.0.0.1:" + open(port_file).read().strip()
            env = dict(os.environ)
            for item in args.env:
                name, _, value = item.partition("=")
                env[name] = value
            result = subprocess.run([part.replace("{address}", address) for part in command],
                                    env=env, timeout=args.timeout)
        finally:
            if server.poll() is None:
                server.send_signal(signal.SIGTERM)
                try:
                    server.wait(timeout=30)
                except subprocess.TimeoutExpired:
                    server.kill()
                    server.wait()
        if server.returncode != 0:
            print(f"run_with_server: the server exited with {server.returncode}", file=sys.stderr)
            return 1
        return result.returncode


if __name__ == "__main__":
    sys.exit(main())
