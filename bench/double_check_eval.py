#!/usr/bin/python3
"""The order-swapped double check (`ar3l-labeler eval --double-check`) against a fake VLM with
a position bias, on the label-accuracy set.

For each bias p the fake VLM (tests/fake_vlm, oracle mode: it knows the truth of every pair of
--dataset) answers "Image 2" with probability p whatever the images, otherwise the truth.
`ar3l-labeler eval` runs twice on one fresh labeler database per p, without and with
--double-check, and the table gives, per run, the accuracy of the accepted labels, the
acceptance rate and the requests (model turns) per accepted label, from the results JSON.

  bench/double_check_eval.py --labeler build/services/labeler/ar3l-labeler \
      --dataset ../shared/datasets/vlm-pairs --bias 0,0.3,0.5 --seed 1 [--invert-task TASK]

Standard library only. Prints a Markdown table; --json FILE also writes the figures.
"""
import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
import urllib.request

HERE = os.path.dirname(os.path.abspath(__file__))
FAKE = os.path.join(HERE, "..", "tests", "fake_vlm", "fake_vlm_server.py")


def start_fake(dataset, workdir):
    port_file = os.path.join(workdir, "fake.port")
    proc = subprocess.Popen(["/usr/bin/python3", FAKE, "--port", "0", "--port-file", port_file,
                             "--dataset", dataset], stdout=subprocess.DEVNULL)
    deadline = time.time() + 60
    while not os.path.exists(port_file):
        if proc.poll() is not None or time.time() > deadline:
            raise SystemExit("the fake VLM did not start")
        time.sleep(0.05)
    return proc, int(open(port_file).read())


def configure(port, config):
    request = urllib.request.Request("http://127.0.0.1:%d/_control/config" % port,
                                     data=json.dumps(config).encode(), method="POST",
                                     headers={"Content-Type": "application/json"})
    with urllib.request.urlopen(request, timeout=10) as reply:
        assert reply.status == 200


def run_eval(args, port, db, out, double_check):
    command = [args.labeler, "eval", "--dataset", args.dataset, "--db", db, "--out", out,
               "--backend", "gemini", "--model", "gemini-2.0-flash", "--prompt", args.prompt,
               "--base-url", "http://127.0.0.1:%d" % port, "--api-key-env", "AR3L_FAKE_KEY",
               "--in-flight", str(args.in_flight), "--progress-interval", "0",
               # The fake knows the truth by file hash: the SoftGym frames (720x720) must go
               # byte for byte, not shrunk to the default 512.
               "--max-image-side", "1024"]
    if double_check:
        command.append("--double-check")
    env = dict(os.environ, AR3L_FAKE_KEY="fake")
    result = subprocess.run(command, env=env, capture_output=True, text=True)
    if result.returncode != 0:
        raise SystemExit("eval failed (%d): %s" % (result.returncode, result.stderr))
    return json.load(open(out))["overall"]


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--labeler", default=os.path.join(HERE, "..", "build", "services",
                                                          "labeler", "ar3l-labeler"))
    parser.add_argument("--dataset", default=os.path.join(HERE, "..", "..", "shared", "datasets",
                                                          "vlm-pairs"))
    parser.add_argument("--bias", default="0,0.3,0.5", help="comma-separated p values")
    parser.add_argument("--seed", type=int, default=1, help="the fake's position_bias_seed")
    parser.add_argument("--prompt", default="S1")
    parser.add_argument("--invert-task", help="underneath, the fake inverts this task's truth")
    parser.add_argument("--in-flight", type=int, default=8)
    parser.add_argument("--json", help="also write the figures here")
    args = parser.parse_args()

    rows = []
    with tempfile.TemporaryDirectory(prefix="ar3l-double-check-") as workdir:
        fake, port = start_fake(args.dataset, workdir)
        try:
            for p in [float(x) for x in args.bias.split(",")]:
                config = {"position_bias": p, "position_bias_seed": args.seed}
                if args.invert_task:
                    config.update(mode="invert_task", task=args.invert_task)
                configure(port, config)
                # A fresh cache per p: the cache key does not know the fake's config.
                db = os.path.join(workdir, "p%s.db" % p)
                for double_check in (False, True):
                    out = os.path.join(workdir, "p%s-%d.json" % (p, double_check))
                    overall = run_eval(args, port, db, out, double_check)
                    rows.append({"p": p, "double_check": double_check, **{
                        k: overall[k] for k in ("n", "labelled", "inconsistent", "invalid", "failed",
                                                "accuracy", "accepted_accuracy", "acceptance_rate",
                                                "vlm_requests", "requests_per_accepted_label")}})
        finally:
            fake.terminate()
            fake.wait(10)

    print("| p | double check | n | accepted | inconsistent | accuracy of accepted labels | "
          "acceptance | requests per accepted label | accuracy (unlabelled = wrong) |")
    print("|---:|---|---:|---:|---:|---:|---:|---:|---:|")
    for r in rows:
        print("| %.1f | %s | %d | %d | %d | %.3f | %.3f | %.2f | %.3f |" % (
            r["p"], "yes" if r["double_check"] else "no", r["n"], r["labelled"], r["inconsistent"],
            r["accepted_accuracy"], r["acceptance_rate"], r["requests_per_accepted_label"],
            r["accuracy"]))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
