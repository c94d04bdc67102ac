"""Checks that docs/configuration.md names every flag of `ar3l-reward-server --help` and of
`ar3l-labeler serve|batch|eval --help` (as `--flag`), and every field of ar3l.v1.SessionConfig
(as `name`). Exits 1 listing what is missing."""
import argparse
import re
import subprocess
import sys

from google.protobuf import descriptor_pb2


def flags_of(command):
    """The flags named by `command` (a --help call); None when the binary lacks the command."""
    result = subprocess.run(command, capture_output=True, text=True, timeout=60)
    if result.returncode != 0:
        if "unknown command" in result.stderr:
            return None
        raise SystemExit(f"{' '.join(command)} failed ({result.returncode}): {result.stderr}")
    return {flag for flag in re.findall(r"--[a-z][a-z0-9-]*", result.stdout) if flag != "--help"}


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--doc", required=True)
    parser.add_argument("--descriptor-set", required=True)
    parser.add_argument("--reward-server", required=True)
    parser.add_argument("--labeler", required=True)
    args = parser.parse_args()
    doc = open(args.doc, encoding="utf-8").read()

    missing = []
    commands = {"ar3l-reward-server": [args.reward_server, "--help"]}
    for sub in ("serve", "batch", "eval"):
        commands[f"ar3l-labeler {sub}"] = [args.labeler, sub, "--help"]
    checked = 0
    for name, command in commands.items():
        flags = flags_of(command)
        if flags is None:
            print(f"{name}: not in this build, not checked")
            continue
        checked += 1
        for flag in sorted(flags):
            if not re.search(r"`" + re.escape(flag) + r"[ =`]", doc):
                missing.append(f"{name}: {flag}")

    descriptor_set = descriptor_pb2.FileDescriptorSet()
    with open(args.descriptor_set, "rb") as f:
        descriptor_set.ParseFromString(f.read())
    for file in descriptor_set.file:
        for message in file.message_type:
            if file.package == "ar3l.v1" and message.name == "SessionConfig":
                for field in message.field:
                    if f"`{field.name}`" not in doc:
                        missing.append(f"SessionConfig.{field.name}")

    if missing:
        print("docs/configuration.md does not document:\n  " + "\n  ".join(missing) +
              "\nAdd them (with their defaults) to docs/configuration.md.", file=sys.stderr)
        return 1
    print(f"docs/configuration.md names every flag of {checked} commands and every "
          "SessionConfig field")
    return 0


if __name__ == "__main__":
    sys.exit(main())
