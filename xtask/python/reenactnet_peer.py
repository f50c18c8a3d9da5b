"""ReenactNet in PyTorch on CPU, the same architecture and step as autoenc's bench.

Prints JSON: median seconds of a training step (16 source + 16 target images, L1, backward,
Adam) at 64² and 128², of the 64² step with a 64² patch branch (two more decoders of the same
code, each against its identity's 16 patches), and of inference at 64² with batch 1 and 16.
"""
import json
import statistics
import sys
import time

import torch
from torch import nn

threads = int(sys.argv[1]) if len(sys.argv) > 1 else 2
torch.set_num_threads(threads)
torch.manual_seed(0)


def encoder(size, chans=(32, 64, 128, 256), latent=512):
    layers, cin = [], 3
    for c in chans:
        layers += [nn.Conv2d(cin, c, 4, 2, 1), nn.LeakyReLU(0.05)]
        cin = c
    side = size >> len(chans)
    return nn.Sequential(*layers, nn.Flatten(), nn.Linear(cin * side * side, latent))


class Decoder(nn.Module):
    def __init__(self, size, chans=(32, 64, 128, 256), latent=512):
        super().__init__()
        self.side, self.deep = size >> len(chans), chans[-1]
        self.dense = nn.Linear(latent, self.deep * self.side * self.side)
        outs = list(reversed(chans[:-1])) + [3]
        layers, cin = [], self.deep
        for i, c in enumerate(outs):
            layers.append(nn.ConvTranspose2d(cin, c, 4, 2, 1))
            if i < len(outs) - 1:
                layers.append(nn.LeakyReLU(0.05))
            cin = c
        self.body = nn.Sequential(*layers)

    def forward(self, z):
        x = self.dense(z).view(z.shape[0], self.deep, self.side, self.side)
        return torch.sigmoid(self.body(x))


def median_time(fn, warmup, reps):
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(reps):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times)


out = {"torch": torch.__version__, "threads": threads}
# Warm-up: the first steps pay for allocation and oneDNN's kernel selection.
for size, warmup, reps in [(64, 10, 30), (128, 5, 10)]:
    enc, ds, dt = encoder(size), Decoder(size), Decoder(size)
    params = list(enc.parameters()) + list(ds.parameters()) + list(dt.parameters())
    out[f"params_{size}"] = sum(p.numel() for p in params)
    opt = torch.optim.Adam(params, lr=3e-4)
    src, tgt = torch.rand(16, 3, size, size), torch.rand(16, 3, size, size)

    def step():
        opt.zero_grad(set_to_none=True)
        z = enc(torch.cat([src, tgt]))
        loss = (ds(z[:16]) - src).abs().mean() + (dt(z[16:]) - tgt).abs().mean()
        loss.backward()
        opt.step()

    out[f"train_step_{size}"] = median_time(step, warmup, reps)

# The patch branch: per identity a second decoder of the shared code, against its patches.
enc, ds, dt, ps, pt = encoder(64), Decoder(64), Decoder(64), Decoder(64), Decoder(64)
params = [p for m in (enc, ds, dt, ps, pt) for p in m.parameters()]
out["params_64_patch64"] = sum(p.numel() for p in params)
opt = torch.optim.Adam(params, lr=3e-4)
src, tgt, psrc, ptgt = (torch.rand(16, 3, 64, 64) for _ in range(4))


def patch_step():
    opt.zero_grad(set_to_none=True)
    z = enc(torch.cat([src, tgt]))
    zs, zt = z[:16], z[16:]
    loss = (ds(zs) - src).abs().mean() + (dt(zt) - tgt).abs().mean()
    loss = loss + (ps(zs) - psrc).abs().mean() + (pt(zt) - ptgt).abs().mean()
    loss.backward()
    opt.step()


out["train_step_64_patch64"] = median_time(patch_step, 10, 30)

enc, dt = encoder(64), Decoder(64)
with torch.no_grad():
    for batch in (1, 16):
        x = torch.rand(batch, 3, 64, 64)
        out[f"inference_64_batch{batch}"] = median_time(lambda: dt(enc(x)), 5, 50)
print(json.dumps(out))
