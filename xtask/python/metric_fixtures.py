"""Metric fixtures from the reference implementations, for metrics/tests/fixtures.rs.

Images are not stored: each case names a recipe (kind, size, seed, range) that the Rust test
rebuilds bit for bit (integer hashing and IEEE double arithmetic in the same order, then a
cast to float32). Every reference runs in float64 on those float32 values.

- scikit-image: skimage.metrics.structural_similarity (defaults: 7x7 uniform window, sample
  covariance), peak_signal_noise_ratio, mean_squared_error;
- pytorch-msssim: pytorch_msssim.ssim (11-tap Gaussian, sigma 1.5, valid convolution);
- Wang et al. 2004: ssim_index.m transcribed in numpy (fspecial('gaussian', 11, 1.5),
  filter2 'valid', population variance);
- numpy: MAE.
"""
import json
import sys

import numpy as np
import torch
from pytorch_msssim import ssim as torch_ssim
from scipy.signal import correlate2d
from skimage.metrics import mean_squared_error, peak_signal_noise_ratio, structural_similarity

M = (1 << 64) - 1


def splitmix(x):
    x = (x + 0x9E3779B97F4A7C15) & M
    z = x
    z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & M
    z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & M
    return z ^ (z >> 31)


def unit(seed, i):
    """Uniform [0, 1) double from (seed, i)."""
    return (splitmix((seed * 0x100000001B3 + i) & M) >> 11) * 2.0**-53


def image_pair(kind, w, h, c, seed, data_range):
    a = np.zeros((h, w, c), dtype=np.float64)
    b = np.zeros((h, w, c), dtype=np.float64)
    for y in range(h):
        for x in range(w):
            for ch in range(c):
                i = (y * w + x) * c + ch
                if kind == "random":
                    va = unit(seed, i)
                    vb = unit(seed + 1, i)
                elif kind == "structured":
                    block = ((x // 4) + (y // 3) + ch) % 2
                    va = 0.15 + 0.7 * block + 0.1 * (x / (w - 1))
                    shifted = (((x + 1) // 4) + (y // 3) + ch) % 2
                    vb = 0.2 + 0.55 * shifted + 0.1 * (y / (h - 1)) + 0.05 * (unit(seed, i) - 0.5)
                elif kind == "near":
                    va = 0.3 + 0.4 * unit(seed, i // 5) + 0.2 * (x / (w - 1))
                    vb = va + 0.004 * (unit(seed + 7, i) - 0.5)
                else:
                    raise ValueError(kind)
                a[y, x, ch] = min(max(va, 0.0), 1.0) * data_range
                b[y, x, ch] = min(max(vb, 0.0), 1.0) * data_range
    # The Rust side holds float32; score exactly those values.
    return a.astype(np.float32).astype(np.float64), b.astype(np.float32).astype(np.float64)


def wang2004(a, b, data_range):
    g = np.exp(-((np.arange(11) - 5.0) ** 2) / (2 * 1.5**2))
    window = np.outer(g, g)
    window /= window.sum()
    c1, c2 = (0.01 * data_range) ** 2, (0.03 * data_range) ** 2
    scores = []
    for ch in range(a.shape[2]):
        x, y = a[:, :, ch], b[:, :, ch]
        f = lambda img: correlate2d(img, window, mode="valid")
        mu1, mu2 = f(x), f(y)
        s1 = f(x * x) - mu1 * mu1
        s2 = f(y * y) - mu2 * mu2
        s12 = f(x * y) - mu1 * mu2
        m = ((2 * mu1 * mu2 + c1) * (2 * s12 + c2)) / ((mu1 * mu1 + mu2 * mu2 + c1) * (s1 + s2 + c2))
        scores.append(m.mean())
    return float(np.mean(scores))


def main(out_path):
    cases = []
    sizes = [(7, 7, 1), (7, 7, 3), (11, 11, 1), (11, 11, 3), (12, 13, 3), (17, 11, 3), (32, 32, 3), (33, 47, 1), (64, 48, 3)]
    for kind in ["random", "structured", "near"]:
        for n, (w, h, c) in enumerate(sizes):
            for data_range in [1.0, 255.0] if n % 3 == 0 else [1.0]:
                seed = 1000 * len(cases) + 17
                a, b = image_pair(kind, w, h, c, seed, data_range)
                expected = {
                    "mae": float(np.mean(np.abs(a - b))),
                    "mse": float(mean_squared_error(a, b)),
                    "psnr": float(peak_signal_noise_ratio(a, b, data_range=data_range)),
                }
                sk = dict(data_range=data_range)
                if c > 1:
                    sk["channel_axis"] = -1
                    expected["ssim_scikit_image"] = float(structural_similarity(a, b, **sk))
                else:
                    expected["ssim_scikit_image"] = float(structural_similarity(a[:, :, 0], b[:, :, 0], **sk))
                if min(w, h) >= 11:
                    expected["ssim_wang2004"] = wang2004(a, b, data_range)
                    ta = torch.from_numpy(a.transpose(2, 0, 1)[None].copy())
                    tb = torch.from_numpy(b.transpose(2, 0, 1)[None].copy())
                    expected["ssim_pytorch_msssim"] = float(torch_ssim(ta, tb, data_range=data_range, size_average=True))
                cases.append(dict(kind=kind, width=w, height=h, channels=c, seed=seed, data_range=data_range, expected=expected))
    versions = {
        "numpy": np.__version__,
        "scikit-image": __import__("skimage").__version__,
        "torch": torch.__version__,
        "pytorch-msssim": __import__("importlib.metadata").metadata.version("pytorch-msssim"),
    }
    with open(out_path, "w") as f:
        json.dump({"generator": "xtask/python/metric_fixtures.py", "versions": versions, "cases": cases}, f, indent=1)
    print(f"wrote {len(cases)} cases to {out_path}")


if __name__ == "__main__":
    main(sys.argv[1])
