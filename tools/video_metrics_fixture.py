"""Writes stages/video/fixtures/skimage_metrics.json: scikit-image's PSNR and SSIM of image
pairs, the peer fixture of stages/video/tests/it/skimage_fixture.rs.

The images are not stored: both this script and the Rust test build them from the recipes below
with integer arithmetic only (a 32-bit hash, shifts, clamps), so they are the same bytes on both
sides. The JSON holds the recipes and scikit-image's numbers.

python3 tools/video_metrics_fixture.py   (needs numpy and scikit-image; writes the JSON)
"""
import json
import os

import numpy as np
import skimage
from skimage.metrics import peak_signal_noise_ratio, structural_similarity

M = 0xFFFFFFFF


def mix(x):
    """lowbias32: a 32-bit integer hash."""
    x &= M
    x ^= x >> 16
    x = (x * 0x7FEB352D) & M
    x ^= x >> 15
    x = (x * 0x846CA68B) & M
    x ^= x >> 16
    return x


def base(kind, h, w, c, seed):
    """An h x w x c image (row-major HWC bytes) of a kind: noise, gradient or scene."""
    out = [0] * (h * w * c)
    # Scene: a noisy table and three rectangles whose corners and colors come from the hash.
    rects = []
    for k in range(3):
        r0 = mix(seed * 7 + k * 3 + 1) % h
        q0 = mix(seed * 7 + k * 3 + 2) % w
        size = 3 + mix(seed * 7 + k * 3 + 3) % max(1, h // 3)
        color = [mix(seed * 11 + k * 5 + ch) % 256 for ch in range(c)]
        rects.append((r0, q0, size, color))
    for r in range(h):
        for q in range(w):
            for ch in range(c):
                i = (r * w + q) * c + ch
                if kind == "noise":
                    v = mix(seed * 2654435761 + i) & 255
                elif kind == "gradient":
                    v = ((r * 3 + q * 2 + ch * 40) * 255) // (3 * (h - 1) + 2 * (w - 1) + 80)
                else:
                    v = 170 + ch * 10 + mix(seed * 2654435761 + i) % 9 - 4
                    for r0, q0, size, color in rects:
                        if r0 <= r < r0 + size and q0 <= q < q0 + size:
                            v = color[ch]
                out[i] = v
    return out


def clamp(v, lo, hi):
    return max(lo, min(hi, v))


def perturb(img, how, h, w, c, arg, seed):
    """The second image of a pair: noise(a), shift(dy, dx), contrast or other."""
    if how == "noise":
        a = arg[0]
        return [clamp(v + mix(seed * 40503 + i) % (2 * a + 1) - a, 0, 255) for i, v in enumerate(img)]
    if how == "shift":
        dy, dx = arg
        out = [0] * len(img)
        for r in range(h):
            for q in range(w):
                rs, qs = clamp(r - dy, 0, h - 1), clamp(q - dx, 0, w - 1)
                for ch in range(c):
                    out[(r * w + q) * c + ch] = img[(rs * w + qs) * c + ch]
        return out
    if how == "contrast":
        return [v * 3 // 4 + 32 for v in img]
    raise ValueError(how)


CASES = [
    # name, (h, w, c), kind, seed, second image: ("other", kind, seed) or (how, arg, seed)
    ("noise_vs_noise", (64, 64, 3), "noise", 1, ("other", "noise", 2)),
    ("gradient_plus_noise", (64, 64, 3), "gradient", 3, ("noise", [3], 4)),
    ("scene_shifted", (64, 64, 3), "scene", 5, ("shift", [2, 1], 0)),
    ("scene_sensor_noise", (64, 64, 3), "scene", 6, ("noise", [2], 7)),
    ("scene_contrast", (64, 64, 3), "scene", 8, ("contrast", [], 0)),
    ("gradient_shifted", (64, 64, 3), "gradient", 9, ("shift", [0, 3], 0)),
    ("scene_vs_scene", (64, 64, 3), "scene", 10, ("other", "scene", 11)),
    ("noise_small_gray", (11, 11, 1), "noise", 12, ("noise", [20], 13)),
    ("scene_16x20", (16, 20, 3), "scene", 14, ("shift", [1, -2], 0)),
    ("scene_gray_64", (64, 64, 1), "scene", 15, ("noise", [6], 16)),
]


def main():
    cases = []
    for name, (h, w, c), kind, seed, second in CASES:
        a = base(kind, h, w, c, seed)
        if second[0] == "other":
            b = base(second[1], h, w, c, second[2])
        else:
            b = perturb(a, second[0], h, w, c, second[1], second[2])
        x = np.array(a, dtype=np.float64).reshape(h, w, c) / 255.0
        y = np.array(b, dtype=np.float64).reshape(h, w, c) / 255.0
        ssim = structural_similarity(
            x, y, gaussian_weights=True, sigma=1.5, use_sample_covariance=False,
            data_range=1.0, channel_axis=-1,
        )
        psnr = peak_signal_noise_ratio(x, y, data_range=1.0)
        cases.append({
            "name": name, "h": h, "w": w, "c": c, "kind": kind, "seed": seed,
            "second": list(second), "ssim": float(ssim), "psnr": float(psnr),
            "checksum_a": sum(a), "checksum_b": sum(b),
        })
    out = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "stages", "video",
                       "fixtures", "skimage_metrics.json")
    with open(out, "w") as f:
        json.dump({"scikit_image": skimage.__version__, "cases": cases}, f, indent=1)
        f.write("\n")


if __name__ == "__main__":
    main()
