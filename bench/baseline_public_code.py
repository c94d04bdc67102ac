#!/usr/bin/python3
"""Baseline: the VLM-AR3L public code's way of computing the dual reward, in PyTorch.

What it measures
----------------
Frames per second of the per-step dual reward for a batch of B environments,
computed exactly the way the authors' public code does it, in-process with
PyTorch on the CPU:

* absolute model: an ensemble of 3 CNN encoders + Linear(512->1) + tanh,
  reward = mean of the 3 outputs (3 encoder passes over x_t);
* relative (Siamese) model: an ensemble of 3; each member is called as
  f(x_{t-k}, x_t) and f(x_t, x_{t-k}) and every call encodes BOTH images
  (4 encoder passes per member, 12 in all);
  p = softmax(mean logits of f(x_{t-k}, x_t)), q = softmax(mean logits of
  f(x_t, x_{t-k})); r_rel = +1 if p[1] > tau and q[0] > tau, -1 if p[0] > tau
  and q[1] > tau, else 0;
* r_dual = alpha * r_abs + (1 - alpha) * r_rel  (alpha 0.5, tau 0.52).

That is 15 encoder passes per frame; this count defines the baseline and is
asserted at start-up.  Inputs are B x 3 x 84 x 84 float tensors in [0, 1]
prepared before the timed loop, so only the reward computation is timed.

Why it is a fair baseline
-------------------------
It is the public code's algorithm, run the way a competent PyTorch user would
run it on this machine (see shared/reference/performance-notes.md):

* torch.inference_mode() and eval() models (no autograd bookkeeping);
* no thread oversubscription: OPENBLAS/MKL/OMP_NUM_THREADS=1 are set before
  torch is imported, and the intra-op pool is set explicitly with
  torch.set_num_threads(T), T tried in {1, 2};
* memory format contiguous NCHW vs channels_last tried per batch size;
* the two images of one Siamese call either encoded separately (as written in
  the public code) or stacked with torch.cat into one 2B-image encoder pass
  (same 15 image encodings per frame, fewer, larger calls);
* glibc malloc told to keep freed memory (mallopt M_MMAP_THRESHOLD 32 MiB,
  M_TRIM_THRESHOLD 1 GiB).  By default glibc hands the multi-MB activation
  buffers back to the kernel after each step and page-faults them in again on
  the next one; measured here that cost up to 10x at batch 16-64 (~30k page
  faults per step).  It is the in-process equivalent of the jemalloc/tcmalloc
  advice for PyTorch CPU inference; --no-malloc-tuning turns it off.

Every combination is measured per batch size and the fastest is reported.
Before timing, every variant is checked to give the same rewards (allclose)
as the naive one (NCHW, separate calls) on the same inputs; a mismatch exits
with status 1.

Timing: per configuration, a warm-up, then windows of cap/4 s until the last
three windows agree within 10 % or the per-configuration time cap is reached;
frames/s = B * steps / time over the last three windows.  The CPU time other
processes used meanwhile is recorded per configuration ("others", in cores):
on these 2-core machines a concurrent build or benchmark makes the 2-thread
configs collapse (OpenMP barriers wait on a descheduled thread).  Disturbed
configurations are re-measured when the machine is quiet again, within
--patience seconds; any that stay disturbed are flagged BUSY and a warning is
printed: such figures are not trustworthy, rerun on a quiet machine.

Output: a table on stdout; with --out FILE a flat JSON object
(baseline_frames_per_s_b<B> per batch, baseline_gemm_gflops = 1024x1024 fp32
matmul rate in this process with the thread count chosen for the largest
batch).

Usage:
    /usr/bin/python3 bench/baseline_public_code.py [--batches 1,16,64]
        [--seconds-per-config S] [--patience S] [--quick] [--out FILE]
        [--no-malloc-tuning]
"""

import os

# Must happen before torch (and its BLAS / OpenMP runtimes) is loaded: BLAS
# libraries start one thread per core on their own, which fights with the
# intra-op pool that torch.set_num_threads() controls below.
for _var in ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "OMP_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import ctypes  # noqa: E402
import itertools  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

import torch  # noqa: E402
import torch.nn as nn  # noqa: E402
import torch.nn.functional as F  # noqa: E402

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import merge_results  # noqa: E402

IMAGE_SIZE = 84
ENSEMBLE = 3
ALPHA = 0.5
TAU = 0.52
ENCODER_PASSES_PER_FRAME = 15
THREAD_CHOICES = (1, 2)
LAYOUTS = ("nchw", "channels_last")
SIAMESE_MODES = ("separate", "stacked")
STABLE_SPREAD = 0.10
BUSY_OTHERS = 0.10  # cores used by other processes above which a figure is flagged


# ----------------------------------------------------------------- networks

class Encoder(nn.Module):
    """The paper's CNN: 4 unpadded convs with ReLU, then flatten."""

    def __init__(self):
        super().__init__()
        self.convs = nn.Sequential(
            nn.Conv2d(3, 16, 5, stride=3), nn.ReLU(),
            nn.Conv2d(16, 32, 3, stride=2), nn.ReLU(),
            nn.Conv2d(32, 64, 3, stride=2), nn.ReLU(),
            nn.Conv2d(64, 128, 3, stride=2), nn.ReLU(),
        )

    def forward(self, x):
        return torch.flatten(self.convs(x), 1)


def flat_dim(encoder, size=IMAGE_SIZE):
    """Flatten width of the encoder at size x size input (512 at 84)."""
    with torch.no_grad():
        return encoder(torch.zeros(1, 3, size, size)).shape[1]


class AbsoluteModel(nn.Module):
    """encoder -> Linear(flat->1) -> tanh; returns shape (B,)."""

    def __init__(self):
        super().__init__()
        self.encoder = Encoder()
        self.head = nn.Linear(flat_dim(self.encoder), 1)

    def forward(self, x):
        return torch.tanh(self.head(self.encoder(x))).squeeze(-1)


class SiameseModel(nn.Module):
    """Shared encoder + Linear(flat->128) + tanh per image; concat -> 64 -> 2 logits.

    forward(x1, x2) encodes both images on every call, as the public code does;
    with stacked=True the two images go through the encoder as one 2B batch.
    """

    def __init__(self):
        super().__init__()
        self.encoder = Encoder()
        self.proj = nn.Linear(flat_dim(self.encoder), 128)
        self.head = nn.Sequential(nn.Linear(256, 64), nn.ReLU(), nn.Linear(64, 2))
        self.stacked = False

    def embed(self, x):
        return torch.tanh(self.proj(self.encoder(x)))

    def forward(self, x1, x2):
        if self.stacked:
            e1, e2 = self.embed(torch.cat([x1, x2], 0)).chunk(2, 0)
        else:
            e1, e2 = self.embed(x1), self.embed(x2)
        return self.head(torch.cat([e1, e2], 1))


def build_models(seed=0):
    """3 absolute + 3 Siamese members, random init, eval mode."""
    torch.manual_seed(seed)
    absolute = [AbsoluteModel().eval() for _ in range(ENSEMBLE)]
    relative = [SiameseModel().eval() for _ in range(ENSEMBLE)]
    return absolute, relative


# ------------------------------------------------------------------- reward

def dual_reward(absolute, relative, x_t, x_tk, alpha=ALPHA, tau=TAU):
    """The public code's per-step reward; returns (r_dual, r_abs, p, q)."""
    r_abs = torch.stack([m(x_t) for m in absolute]).mean(0)
    fwd = torch.stack([m(x_tk, x_t) for m in relative]).mean(0)
    bwd = torch.stack([m(x_t, x_tk) for m in relative]).mean(0)
    p, q = F.softmax(fwd, -1), F.softmax(bwd, -1)
    return alpha * r_abs + (1 - alpha) * relative_reward(p, q, tau), r_abs, p, q


def relative_reward(p, q, tau):
    """+1 if p[1] > tau and q[0] > tau, -1 if p[0] > tau and q[1] > tau, else 0."""
    up = (p[:, 1] > tau) & (q[:, 0] > tau)
    down = (p[:, 0] > tau) & (q[:, 1] > tau)
    return up.float() - down.float()


def make_inputs(batch, seed=1):
    """Distinct random x_t and x_{t-k}, B x 3 x 84 x 84 in [0, 1]."""
    gen = torch.Generator().manual_seed(seed)
    shape = (batch, 3, IMAGE_SIZE, IMAGE_SIZE)
    return torch.rand(shape, generator=gen), torch.rand(shape, generator=gen)


# ------------------------------------------------------------ configuration

def memory_format(layout):
    return torch.channels_last if layout == "channels_last" else torch.contiguous_format


def apply_config(models, inputs, threads, layout, siamese):
    """Set threads, model/input layout and Siamese mode; return converted inputs."""
    absolute, relative = models
    torch.set_num_threads(threads)
    fmt = memory_format(layout)
    for model in absolute + relative:
        model.to(memory_format=fmt)
    for model in relative:
        model.stacked = siamese == "stacked"
    return tuple(x.contiguous(memory_format=fmt) for x in inputs)


def all_configs():
    return list(itertools.product(THREAD_CHOICES, LAYOUTS, SIAMESE_MODES))


def config_name(config):
    threads, layout, siamese = config
    return f"T{threads}/{layout}/{siamese}"


# ------------------------------------------------------------ verification

def count_encoded_images(models, inputs):
    """Images pushed through an encoder for one reward step, per frame."""
    absolute, relative = models
    seen = []
    hooks = [m.encoder.register_forward_hook(lambda _m, args, _o: seen.append(args[0].shape[0]))
             for m in absolute + relative]
    try:
        dual_reward(absolute, relative, *inputs)
    finally:
        for hook in hooks:
            hook.remove()
    return sum(seen) / inputs[0].shape[0]


def check_variants(models, batch=8):
    """Every config must match the naive one and encode 15 images per frame.

    p and q are compared directly: with random weights r_rel is almost always
    0, so comparing r_dual alone would not cover the relative model.
    """
    raw = make_inputs(batch, seed=2)
    naive = (1, "nchw", "separate")
    reference = dual_reward(*models, *apply_config(models, raw, *naive))
    problems = check_relative_rule()
    for config in all_configs():
        problems += compare_config(models, raw, config, reference)
    return problems


def check_relative_rule():
    """The thresholding rule on hand-made p, q (both agree / both disagree / mixed)."""
    p = torch.tensor([[0.2, 0.8], [0.8, 0.2], [0.2, 0.8], [0.51, 0.49]])
    q = torch.tensor([[0.8, 0.2], [0.2, 0.8], [0.2, 0.8], [0.49, 0.51]])
    got = relative_reward(p, q, TAU).tolist()
    return [] if got == [1.0, -1.0, 0.0, 0.0] else [f"relative_reward rule gives {got}"]


def compare_config(models, raw, config, reference):
    """Problems found with one config against the naive reference outputs."""
    inputs = apply_config(models, raw, *config)
    problems = []
    passes = count_encoded_images(models, inputs)
    if passes != ENCODER_PASSES_PER_FRAME:
        problems.append(f"{config_name(config)}: {passes} encoder passes per frame")
    result = dual_reward(*models, *inputs)
    for name, ref, got in zip(("r_dual", "r_abs", "p", "q"), reference, result):
        if not torch.allclose(ref, got, rtol=1e-4, atol=1e-5):
            problems.append(f"{config_name(config)}: {name} differs from naive")
    return problems


# ------------------------------------------------------------- environment

def tune_malloc():
    """Stop glibc from returning freed activation buffers to the kernel each step."""
    try:
        libc = ctypes.CDLL("libc.so.6")
    except OSError:
        return False
    m_trim_threshold, m_mmap_threshold = -1, -3
    ok_mmap = libc.mallopt(m_mmap_threshold, 32 << 20)  # glibc's maximum on 64-bit
    ok_trim = libc.mallopt(m_trim_threshold, 1 << 30)
    return bool(ok_mmap and ok_trim)


def busy_cpu_seconds():
    """CPU seconds the whole machine spent busy (or stolen), from /proc/stat."""
    try:
        with open("/proc/stat", encoding="ascii") as handle:
            fields = [int(v) for v in handle.readline().split()[1:]]
    except (OSError, ValueError):
        return None
    idle = fields[3] + (fields[4] if len(fields) > 4 else 0)  # idle + iowait
    busy = sum(fields[:8]) - idle  # user..steal; guest is already in user
    return busy / os.sysconf("SC_CLK_TCK")


class OtherLoad:
    """Cores used by other processes between start and stop (None if unknown)."""

    def __init__(self):
        self.machine, self.own, self.wall = busy_cpu_seconds(), self._own(), time.perf_counter()

    @staticmethod
    def _own():
        times = os.times()
        return times.user + times.system

    def stop(self):
        machine = busy_cpu_seconds()
        if machine is None or self.machine is None:
            return None
        wall = time.perf_counter() - self.wall
        others = (machine - self.machine) - (self._own() - self.own)
        return max(others, 0.0) / wall


def is_busy(others):
    return others is not None and others > BUSY_OTHERS


def wait_for_quiet(deadline, probe=0.5):
    """Wait until other processes use < BUSY_OTHERS cores over `probe` s; False at deadline."""
    while time.perf_counter() + probe <= deadline:
        load = OtherLoad()
        time.sleep(probe)
        if not is_busy(load.stop()):
            return True
    return False


# ------------------------------------------------------------------ timing

def run_window(step, seconds):
    """Run step() repeatedly for about `seconds`; return (steps, elapsed)."""
    steps, start = 0, time.perf_counter()
    while True:
        step()
        steps += 1
        elapsed = time.perf_counter() - start
        if elapsed >= seconds:
            return steps, elapsed


def is_stable(rates):
    last = rates[-3:]
    return len(last) == 3 and max(last) - min(last) <= STABLE_SPREAD * max(last)


def measure(step, batch, cap):
    """Warm up, then windows of cap/4 s until the last 3 agree within 10 % or cap is hit.

    At least 3 windows are run unless that would take over 2 * cap (a step
    can be slow when other processes hold a core).
    """
    window = cap / 4
    run_window(step, window / 2)
    load, start, windows = OtherLoad(), time.perf_counter(), []
    while True:
        windows.append(run_window(step, window))
        rates = [batch * n / t for n, t in windows]
        elapsed = time.perf_counter() - start
        if is_stable(rates) or (len(rates) >= 3 and elapsed >= cap) or elapsed >= 2 * cap:
            break
    last = windows[-3:]
    fps = batch * sum(n for n, _ in last) / sum(t for _, t in last)
    return {"fps": fps, "windows": len(windows), "stable": is_stable(rates), "others": load.stop()}


def measure_config(models, batch, config, cap):
    """Frames/s of the public-code reward step at one batch size and config."""
    x_t, x_tk = apply_config(models, make_inputs(batch), *config)
    return measure(lambda: dual_reward(*models, x_t, x_tk), batch, cap)


def measure_all(models, batches, cap):
    """{batch: {config: result}} for every batch size and config."""
    return {batch: {config: measure_config(models, batch, config, cap) for config in all_configs()}
            for batch in batches}


def busy_entries(all_results):
    return [(batch, config) for batch, results in all_results.items()
            for config, res in results.items() if is_busy(res["others"])]


def remeasure_busy(models, all_results, cap, deadline):
    """Re-measure configs that shared the CPU with other processes, until the deadline.

    A re-measurement replaces the old one when fewer other-process cores ran
    during it.  Returns the number of re-measurements.
    """
    count = 0
    while busy_entries(all_results) and wait_for_quiet(deadline):
        batch, config = busy_entries(all_results)[0]
        fresh = measure_config(models, batch, config, cap)
        count += 1
        if (fresh["others"] or 0.0) < (all_results[batch][config]["others"] or 0.0):
            all_results[batch][config] = fresh
    return count


def openblas_handle():
    """The process's OpenBLAS (to size its pool for the GEMM probe), or None."""
    for name in ("libopenblas.so.0", "libopenblas.so"):
        try:
            lib = ctypes.CDLL(name)
            lib.openblas_set_num_threads  # noqa: B018 (probe the symbol)
            return lib
        except (OSError, AttributeError):
            continue
    return None


def gemm_gflops(threads, seconds):
    """(GFLOP/s, other-process cores) of a 1024x1024 fp32 matmul on `threads` threads.

    torch.mm goes to OpenBLAS, whose pool is pinned to 1 thread for the
    benchmark above; it is sized to `threads` for this probe only.
    """
    torch.set_num_threads(threads)
    blas = openblas_handle()
    if blas is not None:
        blas.openblas_set_num_threads(threads)
    try:
        a, b = torch.rand(1024, 1024), torch.rand(1024, 1024)
        run_window(lambda: a @ b, seconds / 3)
        load = OtherLoad()
        steps, elapsed = run_window(lambda: a @ b, seconds)
        others = load.stop()
    finally:
        if blas is not None:
            blas.openblas_set_num_threads(1)
    return 2 * 1024 ** 3 * steps / elapsed / 1e9, others


# ------------------------------------------------------------------ report

def format_others(others):
    if others is None:
        return "   n/a"
    return f"{others:6.2f}" + (" BUSY" if is_busy(others) else "")


def print_batch_table(batch, results):
    best = max(results, key=lambda c: results[c]["fps"])
    print(f"\nbatch {batch}: best {config_name(best)} = {results[best]['fps']:.0f} frames/s")
    print(f"  {'config':<28}{'frames/s':>10}  windows  stable  others")
    for config, res in sorted(results.items(), key=lambda kv: -kv[1]["fps"]):
        mark = "yes" if res["stable"] else "no"
        print(f"  {config_name(config):<28}{res['fps']:>10.0f}  {res['windows']:>7}  {mark:>6}"
              f"  {format_others(res['others'])}")


def print_summary(best_by_batch, gemm, gemm_threads, runtime):
    print("\nsummary (public-code way, 15 encoder passes per frame)")
    print(f"  {'batch':>5}  {'frames/s':>9}  config")
    for batch, (config, fps) in best_by_batch.items():
        print(f"  {batch:>5}  {fps:>9.0f}  {config_name(config)}")
    print(f"  GEMM 1024^3 fp32, {gemm_threads} thread(s): {gemm[0]:.1f} GFLOP/s"
          f"  (others {format_others(gemm[1]).strip()})")
    print(f"  total runtime {runtime:.1f} s")


def warn_if_busy(all_results, gemm):
    busy = [f"b{batch} {config_name(config)}" for batch, config in busy_entries(all_results)]
    if is_busy(gemm[1]):
        busy.append("GEMM")
    if busy:
        print(f"WARNING: other processes used > {BUSY_OTHERS} cores during {len(busy)} "
              f"measurement(s) ({', '.join(busy)}); rerun on a quiet machine", file=sys.stderr)


# -------------------------------------------------------------------- main

def parse_args(argv):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--batches", default="1,16,64",
                        help="comma-separated batch sizes (default 1,16,64)")
    parser.add_argument("--seconds-per-config", type=float, default=1.5,
                        help="time cap per configuration after warm-up (default 1.5)")
    parser.add_argument("--patience", type=float, default=30.0,
                        help="extra seconds allowed for waiting out other processes and "
                             "re-measuring configs they disturbed (default 30; 0 = never)")
    parser.add_argument("--quick", action="store_true",
                        help="smoke run: tiny time windows, no re-measuring (numbers not meaningful)")
    parser.add_argument("--out", help="write a flat JSON object of the results here")
    parser.add_argument("--no-malloc-tuning", action="store_true",
                        help="leave glibc malloc at its defaults (for comparison)")
    args = parser.parse_args(argv)
    args.batches = [int(b) for b in args.batches.split(",") if b.strip()]
    if args.quick:
        args.seconds_per_config, args.patience = min(args.seconds_per_config, 0.1), 0.0
    if not args.batches or min(args.batches) < 1 or args.seconds_per_config <= 0:
        parser.error("batches must be positive integers and --seconds-per-config > 0")
    return args


def setup_malloc(skip):
    if skip:
        return "default"
    return "tuned" if tune_malloc() else "default (mallopt failed)"


def verify(models):
    """Run the correctness check; print the outcome; return True if it passed."""
    problems = check_variants(models)
    if problems:
        print("correctness check FAILED:\n  " + "\n  ".join(problems), file=sys.stderr)
        return False
    print(f"correctness: all {len(all_configs())} configs match the naive variant "
          f"(r_dual, r_abs, p, q allclose), {ENCODER_PASSES_PER_FRAME} encoder passes per frame")
    return True


def best_configs(all_results):
    """{batch: (best config, frames/s)}."""
    return {batch: max(((c, r["fps"]) for c, r in results.items()), key=lambda cf: cf[1])
            for batch, results in all_results.items()}


def write_results(path, best_by_batch, gflops):
    flat = {f"baseline_frames_per_s_b{b}": fps for b, (_, fps) in best_by_batch.items()}
    flat["baseline_gemm_gflops"] = gflops
    merge_results.write_flat(path, flat)
    print(f"wrote {path}")


def main(argv=None):
    args = parse_args(sys.argv[1:] if argv is None else argv)
    started = time.perf_counter()
    malloc = setup_malloc(args.no_malloc_tuning)
    print(f"torch {torch.__version__}, {os.cpu_count()} CPUs, {len(all_configs())} configs per batch, "
          f"cap {args.seconds_per_config:g} s, malloc {malloc}, patience {args.patience:g} s")
    models = build_models()
    with torch.inference_mode():
        if not verify(models):
            return 1
        all_results = measure_all(models, args.batches, args.seconds_per_config)
        deadline = time.perf_counter() + args.patience
        redone = remeasure_busy(models, all_results, args.seconds_per_config, deadline)
        best_by_batch = best_configs(all_results)
        gemm_threads = best_by_batch[max(args.batches)][0][0]
        wait_for_quiet(deadline)
        gemm = gemm_gflops(gemm_threads, 0.05 if args.quick else 0.5)
    for batch, results in all_results.items():
        print_batch_table(batch, results)
    if redone:
        print(f"\n{redone} configuration(s) re-measured because other processes used the CPU")
    print_summary(best_by_batch, gemm, gemm_threads, time.perf_counter() - started)
    warn_if_busy(all_results, gemm)
    if args.out:
        write_results(args.out, best_by_batch, gemm[0])
    return 0


if __name__ == "__main__":
    sys.exit(main())
