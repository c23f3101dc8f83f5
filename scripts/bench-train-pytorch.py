#!/usr/bin/env python3
"""Training throughput of the same network in PyTorch (CPU), for a side-by-side comparison with
`tello-yaw bench --train`. Not part of the test suite (needs `pip install torch`).

    python3 scripts/bench-train-pytorch.py [--arch NAME|FILE.json] [--batch 16] [--threads 1]
                                           [--steps 20] [--json]

The network is built from the project's own description (`Arch`): a preset name is looked up
with `tello-yaw model presets --json` (binary from $TELLO_YAW or target/release/tello-yaw), a
file is read as JSON. Default: the paper's TrailNet leaky0.05. Conv (square kernel, stride,
zero padding) [-> BatchNorm] -> activation [-> MaxPool 2x2], global average pool, dense layers
with their activation, dropout; then the head's linear layer: tanh + MSE (regression),
cross-entropy against one-hot classes (class3) or soft labels (bins). Adam lr 1e-4; random
inputs of the network's size in [-1, 1]; two warm-up steps, then `steps` timed full steps
(forward, loss, backward, update). Prints samples/s like `bench --train`.
"""
import argparse, json, os, subprocess, sys, time
import torch
import torch.nn as nn


def load_arch(name):
    if name.endswith(".json") or os.path.isfile(name):
        with open(name) as f:
            return json.load(f)
    binary = os.environ.get("TELLO_YAW", "target/release/tello-yaw")
    out = subprocess.run([binary, "model", "presets", "--json"], check=True,
                         capture_output=True, text=True).stdout
    presets = {a["name"]: a for a in json.loads(out)}
    key = name if name in presets else f"trailnet-{name}"
    if key not in presets:
        sys.exit(f"unknown preset {name!r}; known: {', '.join(presets)}")
    return presets[key]


def activation(a):
    kind = a["kind"]
    if kind == "tanh":
        return nn.Tanh()
    if kind == "relu":
        return nn.ReLU()
    return nn.LeakyReLU(a["alpha"])


def build(arch):
    layers, c = [], 3
    h, w = arch["input"]["height"], arch["input"]["width"]
    flat = None
    for l in arch["layers"]:
        kind = l["kind"]
        if kind == "conv":
            layers.append(nn.Conv2d(c, l["maps"], l["k"], stride=l["stride"], padding=l["pad"]))
            if l["batch_norm"]:
                layers.append(nn.BatchNorm2d(l["maps"]))
            layers.append(activation(l["act"]))
            h = (h + 2 * l["pad"] - l["k"]) // l["stride"] + 1
            w = (w + 2 * l["pad"] - l["k"]) // l["stride"] + 1
            if l["pool"]:
                layers.append(nn.MaxPool2d(2))
                h, w = h // 2, w // 2
            c = l["maps"]
        elif kind == "global-avg-pool":
            layers += [nn.AdaptiveAvgPool2d(1), nn.Flatten()]
            flat = c
        elif kind == "dense":
            if flat is None:
                layers.append(nn.Flatten())
                flat = c * h * w
            layers += [nn.Linear(flat, l["units"]), activation(l["act"])]
            flat = l["units"]
        elif kind == "dropout":
            layers.append(nn.Dropout(l["p"]))
    if flat is None:
        layers.append(nn.Flatten())
        flat = c * h * w
    head = arch["head"]
    outs = {"regression": 1, "class3": 3}.get(head["kind"], head.get("n"))
    layers.append(nn.Linear(flat, outs))
    if head["kind"] == "regression":
        layers.append(nn.Tanh())
    return nn.Sequential(*layers), outs


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--arch", default="leaky0.05")
    p.add_argument("--batch", type=int, default=16)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--steps", type=int, default=20)
    p.add_argument("--json", action="store_true")
    a = p.parse_args()
    arch = load_arch(a.arch)
    torch.set_num_threads(a.threads)
    torch.manual_seed(1)
    net, outs = build(arch)
    net.train()
    opt = torch.optim.Adam(net.parameters(), lr=1e-4)
    h, w = arch["input"]["height"], arch["input"]["width"]
    x = torch.rand(a.batch, 3, h, w) * 2 - 1
    regression = arch["head"]["kind"] == "regression"
    if regression:
        y = torch.rand(a.batch, 1) * 2 - 1
        loss_fn = nn.MSELoss()
    else:
        y = torch.softmax(torch.randn(a.batch, outs), dim=1)
        loss_fn = lambda z, t: -(torch.log_softmax(z, dim=1) * t).sum(dim=1).mean()

    def step():
        opt.zero_grad()
        loss = loss_fn(net(x), y)
        loss.backward()
        opt.step()

    for _ in range(2):
        step()
    t0 = time.perf_counter()
    for _ in range(a.steps):
        step()
    s = time.perf_counter() - t0
    rate = a.steps * a.batch / s
    if a.json:
        print(json.dumps({"runtime": f"pytorch {torch.__version__}", "arch": arch["name"],
                          "batch": a.batch, "threads": a.threads, "steps": a.steps,
                          "samples_per_s": rate, "step_ms": s * 1e3 / a.steps}))
    else:
        print(f"pytorch {torch.__version__} {arch['name']} batch {a.batch} threads {a.threads}: "
              f"{rate:.1f} samples/s ({s * 1e3 / a.steps:.1f} ms/step, {a.steps} steps)")


if __name__ == "__main__":
    main()
