"""Summarise a keyframe dataset and draw a contact sheet of it.

    python -m demos.inspect DS [--samples 4] [--out DS/contact_sheet.png]

The first line printed is ``samples: N``. The contact sheet shows every camera view of a
few samples with the next keyframe's TCP position projected into each view (a cross;
green when the gripper is to be open, red when closed).
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import Counter
from pathlib import Path

import h5py
import numpy as np

from sgr.data import keys
from sgr.utils.interrupt import command


def project(points: np.ndarray, intrinsic: np.ndarray, extrinsic: np.ndarray) -> np.ndarray:
    """World points ``(P, 3)`` -> pixel coordinates ``(P, 2)`` (u = column, v = row) and depth.

    Returns ``(P, 3)``: u, v, z (z <= 0 means behind the camera)."""
    cam = points @ extrinsic[:, :3].T + extrinsic[:, 3]
    uv = cam @ intrinsic.T
    z = cam[:, 2:3]
    return np.concatenate([uv[:, :2] / np.where(np.abs(z) < 1e-9, 1e-9, z), z], axis=1)


def summary(ds: Path) -> list[str]:
    with h5py.File(ds / keys.SAMPLES_FILE, "r") as f:
        n = len(f[keys.STEP])
        cams = list(f.attrs[keys.ATTR_CAMERAS])
        eps = np.unique(f[keys.EPISODE_ID][:])
        instr = Counter(s.decode() if isinstance(s, bytes) else s for s in f[keys.INSTRUCTION][:])
        attrs = Counter(s.decode() if isinstance(s, bytes) else s for s in f[keys.TARGET_ATTRIBUTE][:])
        pos = f[keys.ACTION_POS][:]
        opened = f[keys.ACTION_OPEN][:]
        ign = f[keys.ACTION_IGNORE_COLLISIONS][:]
        size = tuple(int(x) for x in f.attrs[keys.ATTR_CAMERA_SIZE])
        env_id = f.attrs[keys.ATTR_ENV_ID]
    meta = json.loads((ds / keys.META_FILE).read_text()) if (ds / keys.META_FILE).exists() else {}
    lines = [
        f"samples: {n}",
        f"env_id: {env_id}  split: {meta.get('split', '?')}  episodes: {len(eps)}  cameras: {', '.join(cams)} "
        f"({size[0]}x{size[1]})",
        f"sampling: every_n={meta.get('sampling', {}).get('every_n', '?')}  "
        f"samples/episode: {n / max(len(eps), 1):.1f}",
        f"action pos min {np.round(pos.min(0), 3).tolist()} max {np.round(pos.max(0), 3).tolist()}",
        f"gripper open: {opened.mean():.2f}  ignore collisions: {ign.mean():.2f}",
        f"target attributes: {dict(attrs.most_common(10))}",
        "instructions: " + "; ".join(f"{k!r} x{v}" for k, v in instr.most_common(3)),
    ]
    if meta.get("seconds_per_sample") is not None:
        lines.append(
            f"built: {meta['seconds']} s, {meta.get('wall_seconds_per_sample')} s per sample wall clock "
            f"with {meta.get('workers', 1)} worker(s)"
        )
    return lines


def contact_sheet(ds: Path, out: Path, n_samples: int = 4) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    with h5py.File(ds / keys.SAMPLES_FILE, "r") as f:
        total = len(f[keys.STEP])
        cams = list(f.attrs[keys.ATTR_CAMERAS])
        idx = np.unique(np.linspace(0, total - 1, min(n_samples, total)).round().astype(int))
        fig, axes = plt.subplots(len(idx), len(cams), figsize=(2.5 * len(cams), 2.7 * len(idx)), squeeze=False)
        for r, i in enumerate(idx):
            pos = f[keys.ACTION_POS][i][None]
            color = "lime" if f[keys.ACTION_OPEN][i] else "red"
            for c, cam in enumerate(cams):
                ax = axes[r, c]
                img = f[keys.obs_key(cam, keys.RGB)][i]
                ax.imshow(img)
                u, v, z = project(
                    pos, f[keys.obs_key(cam, keys.INTRINSIC)][i], f[keys.obs_key(cam, keys.EXTRINSIC)][i]
                )[0]
                if z > 0 and 0 <= u < img.shape[1] and 0 <= v < img.shape[0]:
                    ax.plot(u, v, marker="+", color=color, markersize=14, markeredgewidth=2)
                ax.set_xticks([])
                ax.set_yticks([])
                if r == 0:
                    ax.set_title(cam, fontsize=9)
            instr = f[keys.INSTRUCTION][i]
            instr = instr.decode() if isinstance(instr, bytes) else instr
            axes[r, 0].set_ylabel(f'ep {f[keys.EPISODE_ID][i]} step {f[keys.STEP][i]}\n"{instr}"', fontsize=7)
    fig.tight_layout()
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m demos.inspect", description=__doc__.splitlines()[0])
    parser.add_argument("dataset")
    parser.add_argument("--samples", type=int, default=4)
    parser.add_argument("--out", default=None, help="contact sheet PNG (default DS/contact_sheet.png)")
    args = parser.parse_args(argv)
    ds = Path(args.dataset)
    path = ds / keys.SAMPLES_FILE
    if not path.is_file():
        print(
            f"demos.inspect: {path}: missing (build one with `python -m demos.build_dataset`)",
            file=sys.stderr,
        )
        return 2
    if args.samples < 1:
        print(f"demos.inspect: --samples {args.samples}: must be at least 1", file=sys.stderr)
        return 2
    out = Path(args.out) if args.out else ds / "contact_sheet.png"
    if out.suffix.lower() != ".png":
        print(
            f"demos.inspect: --out {out}: the contact sheet is a PNG file; pass a path ending in .png",
            file=sys.stderr,
        )
        return 2
    if not out.parent.is_dir():
        print(f"demos.inspect: --out {out}: directory {out.parent} does not exist", file=sys.stderr)
        return 2
    from sgr.utils.paths import check_out_file

    try:
        check_out_file(out, suffix=".png")
    except ValueError as e:
        print(f"demos.inspect: {e}", file=sys.stderr)
        return 2
    try:
        lines = summary(ds)
        sheet = contact_sheet(ds, out, args.samples)
    except (OSError, KeyError) as e:
        print(f"demos.inspect: {path}: not a readable SGR dataset ({e})", file=sys.stderr)
        return 2
    print("\n".join(lines))
    print(f"contact sheet: {sheet}")
    return 0


cli = command(main, "demos.inspect")

if __name__ == "__main__":
    cli()
