"""scikit-image's Wiener deconvolution on the grids exported by examples/quality.rs.

`skimage_wiener.py time CSV` instead times the plain scikit-image path on one window of
x,y,h,value rows on a 1 cm lattice (what examples/speed.rs writes): load the CSV, grid
it, remove the median baseline, Wiener-deconvolve with the paper's kernel at the median
height, threshold. Prints one JSON line with the median times.

Each case folder holds grid.npy (baseline-removed scan), support.npy, kernel.npy (the
paper's kernel, unit sum, centred) and truth.npy (true footprint on the same cells).
For every case the `balance` is tuned WITH THE TRUTH IN HAND (grid search maximising
IoU after the same threshold rule as demine: 0.3 of the 99.5th percentile of positive
values on supported cells), so this is the best the plain filter can do. Writes
estimate.npy and result.json per case and prints one line per case.
"""

import json
import os
import sys
import time

import numpy as np
from skimage.restoration import wiener


def segment(est, support, frac=0.3):
    vals = est[support & (est > 0)]
    if vals.size == 0:
        return np.zeros_like(support)
    return support & (est > frac * np.percentile(vals, 99.5))


def iou(a, b):
    union = np.logical_or(a, b).sum()
    return 1.0 if union == 0 else np.logical_and(a, b).sum() / union


def run_case(folder):
    grid = np.load(os.path.join(folder, "grid.npy"))
    support = np.load(os.path.join(folder, "support.npy")) > 0.5
    kernel = np.load(os.path.join(folder, "kernel.npy"))
    truth = np.load(os.path.join(folder, "truth.npy")) > 0.5
    scale = np.abs(grid).max() or 1.0
    # Zero-pad by the kernel's half size (the filter needs the PSF to fit, and padding
    # keeps its periodic wrap-around off the data), crop back afterwards.
    my, mx = kernel.shape[0] // 2 + 1, kernel.shape[1] // 2 + 1
    image = np.pad(grid / scale, ((my, my), (mx, mx)))
    crop = (slice(my, my + grid.shape[0]), slice(mx, mx + grid.shape[1]))
    best = (-1.0, None, None)
    for balance in np.logspace(-5, 2, 36):
        est = wiener(image, kernel, balance, clip=False)[crop]
        score = iou(segment(est, support), truth)
        if score > best[0]:
            best = (score, balance, est)
    score, balance, est = best
    times = []
    for _ in range(5):
        t0 = time.perf_counter()
        wiener(image, kernel, balance, clip=False)
        times.append(time.perf_counter() - t0)
    seconds = float(np.median(times))
    np.save(os.path.join(folder, "estimate.npy"), est * scale)
    result = {"balance": float(balance), "grid_iou": float(score), "wiener_s": seconds}
    with open(os.path.join(folder, "result.json"), "w") as f:
        json.dump(result, f)
    print(f"{os.path.basename(folder)} balance={balance:.3g} grid_iou={score:.3f} wiener={seconds * 1e3:.2f} ms")


def paper_kernel(cell, z, margin):
    offsets = np.arange(-margin, margin + 1) * cell
    dx, dy = np.meshgrid(offsets, offsets)
    k = 1.0 / (dx**2 + dy**2 + z**2) ** 3
    return k / k.sum()


def csv_to_mask(path, cell=0.01, balance=0.1):
    data = np.loadtxt(path, delimiter=",", skiprows=1)
    x, y, h, v = data[:, 0], data[:, 1], data[:, 2], data[:, 3]
    i = np.rint((x - x.min()) / cell).astype(int)
    j = np.rint((y - y.min()) / cell).astype(int)
    grid = np.zeros((j.max() + 1, i.max() + 1))
    grid[j, i] = v - np.median(v)
    z = float(np.median(h))
    kernel = paper_kernel(cell, z, int(np.ceil(3 * z / cell)))
    m = kernel.shape[0] // 2 + 1
    image = np.pad(grid, m)
    t0 = time.perf_counter()
    est = wiener(image, kernel, balance, clip=False)[m:-m, m:-m]
    wiener_s = time.perf_counter() - t0
    pos = est[est > 0]
    mask = est > 0.3 * np.percentile(pos, 99.5) if pos.size else np.zeros_like(est, bool)
    return mask, wiener_s


def time_csv(path, runs=20):
    totals, calls = [], []
    for _ in range(runs):
        t0 = time.perf_counter()
        mask, wiener_s = csv_to_mask(path)
        totals.append(time.perf_counter() - t0)
        calls.append(wiener_s)
    print(json.dumps({
        "script_s": float(np.median(totals)),
        "wiener_s": float(np.median(calls)),
        "mask_cells": int(mask.sum()),
    }))


def main():
    if sys.argv[1] == "time":
        time_csv(sys.argv[2])
        return
    root = sys.argv[1]
    for case in sorted(os.listdir(root)):
        folder = os.path.join(root, case)
        if os.path.isdir(folder):
            run_case(folder)


if __name__ == "__main__":
    main()
