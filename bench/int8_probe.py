#!/usr/bin/env python3
"""int8 probe for docs/benchmarks.md ("int8: tried, measured, dropped"): the paper's CNN encoder
(Conv 3->16 k5 s3, 16->32, 32->64, 64->128 k3 s2, ReLU after each) statically quantized with
LibTorch's eager-mode flow (conv + ReLU fused, calibrated on 256 random 84 x 84 frames), timed
at batch 64 on one thread, one member alone and six members as grouped convolutions (the
layout of the engine's bf16 path), against the same float model. Usage:
    /usr/bin/python3 bench/int8_probe.py [onednn|qnnpack]
Prints per member: milliseconds per batch of 64 in fp32 and bf16 (oneDNN, packed, as the engine
runs them) and int8, and int8's largest feature difference from float.
"""
import sys
import time

import torch
import torch.ao.quantization as tq


def timed_us(fn, rounds=100):
    for _ in range(10):
        fn()
    start = time.perf_counter()
    for _ in range(rounds):
        fn()
    return (time.perf_counter() - start) / rounds * 1e6


class Encoder(torch.nn.Module):
    """`members` copies of the CNN side by side: one first conv, grouped convs after it."""

    def __init__(self, members: int) -> None:
        super().__init__()
        g = members
        self.quant, self.dequant = tq.QuantStub(), tq.DeQuantStub()
        self.c1, self.r1 = torch.nn.Conv2d(3, 16 * g, 5, 3), torch.nn.ReLU()
        self.c2, self.r2 = torch.nn.Conv2d(16 * g, 32 * g, 3, 2, groups=g), torch.nn.ReLU()
        self.c3, self.r3 = torch.nn.Conv2d(32 * g, 64 * g, 3, 2, groups=g), torch.nn.ReLU()
        self.c4, self.r4 = torch.nn.Conv2d(64 * g, 128 * g, 3, 2, groups=g), torch.nn.ReLU()

    def forward(self, x):
        x = self.quant(x)
        x = self.r1(self.c1(x))
        x = self.r2(self.c2(x))
        x = self.r3(self.c3(x))
        x = self.r4(self.c4(x))
        return self.dequant(x)


def packed_oneDNN_us(model: Encoder, members: int, dtype, x) -> float:
    """The float model's convolutions as the engine runs them: oneDNN tensors, weights packed
    once, ReLU in place; fp32 or bf16."""
    layers = []
    for conv in (model.c1, model.c2, model.c3, model.c4):
        weight = torch._C._nn.mkldnn_reorder_conv2d_weight(
            conv.weight.detach().to_mkldnn(dtype), [0, 0], list(conv.stride), [1, 1], conv.groups)
        layers.append((weight, conv.bias.detach().to_mkldnn(), list(conv.stride), conv.groups))

    def run():
        a = x.to_mkldnn(dtype)
        for weight, bias, stride, groups in layers:
            a = torch.mkldnn_convolution(a, weight, bias, [0, 0], stride, [1, 1], groups)
            a.relu_()
        return a.to_dense(torch.float32)

    return timed_us(run)


def main() -> int:
    engine = sys.argv[1] if len(sys.argv) > 1 else "onednn"
    if engine not in torch.backends.quantized.supported_engines:
        print(f"int8_probe: engine {engine} not in {torch.backends.quantized.supported_engines}")
        return 1
    torch.backends.quantized.engine = engine
    torch.set_num_threads(1)
    torch.manual_seed(0)
    for members in (1, 6):
        model = Encoder(members).eval()
        reference = Encoder(members).eval()
        reference.load_state_dict(model.state_dict())
        model.qconfig = tq.get_default_qconfig(engine)
        tq.fuse_modules(model, [["c1", "r1"], ["c2", "r2"], ["c3", "r3"], ["c4", "r4"]],
                        inplace=True)  # fmt: skip
        tq.prepare(model, inplace=True)
        with torch.inference_mode():
            model(torch.rand(256, 3, 84, 84))  # calibration
        tq.convert(model, inplace=True)
        x = torch.rand(64, 3, 84, 84)
        with torch.inference_mode():
            us = timed_us(lambda: model(x))
            error = (model(x) - reference(x)).abs().max().item()
            scale = reference(x).abs().max().item()
            fp32 = packed_oneDNN_us(reference, members, torch.float32, x)
            bf16 = packed_oneDNN_us(reference, members, torch.bfloat16, x)
        print(f"{members} member(s), ms per member at b64: fp32 {fp32 / members / 1000:.2f}, "
              f"bf16 {bf16 / members / 1000:.2f}, {engine} int8 {us / members / 1000:.2f}; "
              f"int8's max feature error {error:.4f} (features up to {scale:.3f})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
