#!/usr/bin/env python3
"""How `starcal calibrate`, `diagnose` and `ekf` grow with the work (issue 16).

    cargo build --release -p starcal-cli && python3 benches/scaling.py [--quick] [--out DIR]

Two sweeps of synthetic fields (`starcal simulate --synthetic`: uniform stars through the
camera, 0.05 px of noise, seed 1):

- stars per frame 10 .. 10^5 in one frame;
- frames 1 .. 10^4 of 20 stars each.

Each point is the wall time of one command (the best of three below 2 s, else one run), the
process start and file reading included. The exponent of each curve is the least-squares
slope of log(time) on log(size) over its points at or above a thirtieth of the largest size
(where the fixed cost of a few milliseconds no longer counts). Writes DIR/scaling.csv and, with
matplotlib, DIR/scaling.png (default DIR: benches); prints the table. `--quick` stops each
sweep a decade early (for a look, not for the README).

`ekf` needs an angle_thermal camera and temperatures: the fields are imaged through the GEO
scenario's camera (`starcal scenario geo`) and every star gets temp_c = 0.
"""
import argparse
import math
import os
import pathlib
import subprocess
import sys
import tempfile
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]
CLI = ROOT / "target" / "release" / "starcal"
STARS = [10, 30, 100, 300, 1000, 3000, 10_000, 30_000, 100_000]
FRAMES = [1, 3, 10, 30, 100, 300, 1000, 3000, 10_000]
COMMANDS = ("calibrate", "diagnose", "ekf")


def run(args):
    subprocess.run([str(CLI), *args], check=True, stdout=subprocess.DEVNULL,
                   stderr=subprocess.DEVNULL)


def timed(args):
    best = math.inf
    for _ in range(3):
        t = time.perf_counter()
        run(args)
        best = min(best, time.perf_counter() - t)
        if best > 2.0:
            break
    return best


def with_temperature(src, dst):
    """Copies an OBS.csv with a temp_c column of zeros (for the EKF)."""
    with open(src) as f, open(dst, "w") as g:
        for line in f:
            if line.startswith("#"):
                g.write(line)
            elif line.startswith("frame,"):
                g.write(line.rstrip("\n") + ",temp_c\n")
            else:
                g.write(line.rstrip("\n") + ",0.0\n")


def exponent(sizes, times):
    pts = [(math.log(s), math.log(t)) for s, t in zip(sizes, times) if s >= max(sizes) / 30]
    if len(pts) < 2:
        return float("nan")
    mx = sum(p[0] for p in pts) / len(pts)
    my = sum(p[1] for p in pts) / len(pts)
    sxx = sum((p[0] - mx) ** 2 for p in pts)
    return sum((p[0] - mx) * (p[1] - my) for p in pts) / sxx


def sweep(d, cam, geo_cam, kind, sizes):
    rows = []
    for n in sizes:
        frames, stars = (1, n) if kind == "stars" else (n, 20)
        obs = os.path.join(d, f"{kind}_{n}.csv")
        obs_t = os.path.join(d, f"{kind}_{n}_t.csv")
        obs_g = os.path.join(d, f"{kind}_{n}_g.csv")
        run(["simulate", "--camera", cam, "--synthetic", "--frames", str(frames), "--stars",
             str(stars), "--noise-px", "0.05", "--out", obs])
        run(["simulate", "--camera", geo_cam, "--synthetic", "--frames", str(frames), "--stars",
             str(stars), "--noise-px", "0.05", "--out", obs_g])
        with_temperature(obs_g, obs_t)
        t = {
            "calibrate": timed(["calibrate", obs, "--camera", cam]),
            "diagnose": timed(["diagnose", obs, "--camera", cam]),
            "ekf": timed(["ekf", obs_t, "--camera", geo_cam, "--form", "information"]),
        }
        rows.append((kind, n, frames * stars, t))
        print(f"{kind:6s} {n:>7d}  " + "  ".join(f"{c} {t[c]:8.3f} s" for c in COMMANDS),
              flush=True)
    return rows


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="each sweep a decade shorter")
    ap.add_argument("--out", default=str(ROOT / "benches"), help="folder of scaling.csv/png")
    a = ap.parse_args()
    if not CLI.exists():
        sys.exit(f"{CLI} not found: cargo build --release -p starcal-cli")
    stars = STARS[:-2] if a.quick else STARS
    frames = FRAMES[:-2] if a.quick else FRAMES
    out = pathlib.Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as d:
        cam = os.path.join(d, "camera.toml")
        with open(ROOT / "data" / "zy3" / "camera.toml") as f, open(cam, "w") as g:
            g.write(f.read() + "noise_px = 0.05\n")
        run(["scenario", "geo", "--out", os.path.join(d, "geo"), "--stride", "100"])
        geo_cam = os.path.join(d, "geo", "camera.toml")
        rows = sweep(d, cam, geo_cam, "stars", stars) + sweep(d, cam, geo_cam, "frames", frames)
    with open(out / "scaling.csv", "w") as f:
        f.write("sweep,size,stars_total," + ",".join(f"{c}_s" for c in COMMANDS) + "\n")
        for kind, n, total, t in rows:
            f.write(f"{kind},{n},{total}," + ",".join(f"{t[c]:.4f}" for c in COMMANDS) + "\n")
    print("\nfitted exponents (time ~ size^p over the top decade and a half):")
    fits = {}
    for kind in ("stars", "frames"):
        sel = [r for r in rows if r[0] == kind]
        for c in COMMANDS:
            fits[(kind, c)] = exponent([r[1] for r in sel], [r[3][c] for r in sel])
        print(f"  {kind:6s} " + "  ".join(f"{c} {fits[(kind, c)]:.2f}" for c in COMMANDS))
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        print("matplotlib not installed: no scaling.png")
        return
    fig, axes = plt.subplots(1, 2, figsize=(10, 4), sharey=True)
    for ax, kind, label in ((axes[0], "stars", "stars in one frame"),
                            (axes[1], "frames", "frames of 20 stars")):
        sel = [r for r in rows if r[0] == kind]
        for c in COMMANDS:
            ax.loglog([r[1] for r in sel], [r[3][c] for r in sel], "o-",
                      label=f"{c} (p = {fits[(kind, c)]:.2f})")
        ax.set_xlabel(label)
        ax.grid(True, which="both", lw=0.3)
        ax.legend(fontsize=8)
    axes[0].set_ylabel("wall time, s (one command)")
    fig.suptitle("starcal on synthetic fields (benches/scaling.py)")
    fig.tight_layout()
    fig.savefig(out / "scaling.png", dpi=110)
    print(f"wrote {out / 'scaling.csv'} and {out / 'scaling.png'}")


if __name__ == "__main__":
    main()
