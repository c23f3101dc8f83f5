#!/usr/bin/env python3
"""Training throughput of the same TrailNet in PyTorch (CPU), for a side-by-side comparison with
`examples/train_bench.rs`. Not part of the test suite (needs `pip install torch`).

    python3 scripts/bench-train-pytorch.py [batch] [threads] [steps]

Network as in src/train/net.rs (leaky0.05): 4 x [Conv 4x4/32 -> LeakyReLU(0.05) -> MaxPool 2] ->
Linear 288->200 -> LeakyReLU -> Linear 200->1 -> tanh; MSE, Adam lr 1e-4; random 1x3x101x101
inputs in [-1, 1]; two warm-up steps, then `steps` timed full steps (forward, backward, update).
Prints samples/s like train_bench.
"""
import sys, time
import torch
import torch.nn as nn


def trailnet():
    layers, c = [], 3
    for _ in range(4):
        layers += [nn.Conv2d(c, 32, 4), nn.LeakyReLU(0.05), nn.MaxPool2d(2)]
        c = 32
    layers += [nn.Flatten(), nn.Linear(288, 200), nn.LeakyReLU(0.05), nn.Linear(200, 1), nn.Tanh()]
    return nn.Sequential(*layers)


def main():
    batch = int(sys.argv[1]) if len(sys.argv) > 1 else 16
    threads = int(sys.argv[2]) if len(sys.argv) > 2 else 1
    steps = int(sys.argv[3]) if len(sys.argv) > 3 else 20
    torch.set_num_threads(threads)
    torch.manual_seed(1)
    net = trailnet()
    opt = torch.optim.Adam(net.parameters(), lr=1e-4)
    x = torch.rand(batch, 3, 101, 101) * 2 - 1
    y = torch.rand(batch, 1) * 2 - 1
    loss_fn = nn.MSELoss()

    def step():
        opt.zero_grad()
        loss = loss_fn(net(x), y)
        loss.backward()
        opt.step()

    for _ in range(2):
        step()
    t0 = time.perf_counter()
    for _ in range(steps):
        step()
    s = time.perf_counter() - t0
    print(f"pytorch {torch.__version__} batch {batch} threads {threads}: {steps * batch / s:.1f} "
          f"samples/s ({s * 1e3 / steps:.1f} ms/step, {steps} steps)")


if __name__ == "__main__":
    main()
