#!/usr/bin/env python3
"""Fig. 4 of the paper from rlflow runs: learning curves, one panel per (env, algorithm).

Input: JSON lines, each the document of `rlflow-cli train ALGO ENV --seed S
--episodes N --curve --json` (its `curve` is the 1000-episode moving average
of the training score, a point every 100 episodes). Output: one SVG, with
every seed's curve thin and their median thick, and each panel titled with
its seeds and budget. Standard library only, so it runs wherever the CLI does.

    python3 bench/fig4.py runs/*.jsonl -o docs/fig4.svg
"""
import argparse
import json
import statistics
from collections import defaultdict

W, H, PAD = 300, 200, 38
COLOURS = {"ppo": "#1f77b4", "a2c": "#2ca02c", "ql": "#d62728"}
ENVS = ["TGV", "ABC", "TURB"]
ALGOS = ["ppo", "a2c", "ql"]


def panel(x0, y0, runs, title):
    """One panel's SVG: axes, every seed's curve, their median."""
    out = [f'<g transform="translate({x0},{y0})">',
           f'<rect x="{PAD}" y="10" width="{W - PAD - 8}" height="{H - PAD - 10}" fill="none" stroke="#999"/>',
           f'<text x="{W / 2}" y="8" font-size="10" text-anchor="middle">{title}</text>']
    if not runs:
        out.append(f'<text x="{W / 2}" y="{H / 2}" font-size="10" text-anchor="middle" fill="#999">not run</text></g>')
        return out
    xmax = max(p["episode"] for r in runs for p in r["curve"])
    ys = [p["score"] for r in runs for p in r["curve"]]
    ymin, ymax = min(0.0, min(ys)), max(ys) * 1.05
    sx = lambda e: PAD + (W - PAD - 8) * e / xmax
    sy = lambda s: 10 + (H - PAD - 10) * (1 - (s - ymin) / (ymax - ymin))
    for t in (ymin, (ymin + ymax) / 2, ymax):
        out.append(f'<text x="{PAD - 3}" y="{sy(t) + 3:.1f}" font-size="8" text-anchor="end">{t:.2f}</text>')
    for t in (0, xmax / 2, xmax):
        out.append(f'<text x="{sx(t):.1f}" y="{H - PAD + 12}" font-size="8" text-anchor="middle">{int(t):,}</text>')
    out.append(f'<text x="{W / 2}" y="{H - PAD + 24}" font-size="8" text-anchor="middle">episodes</text>')
    colour = COLOURS[runs[0]["algo"]]
    for r in runs:
        pts = " ".join(f'{sx(p["episode"]):.1f},{sy(p["score"]):.1f}' for p in r["curve"])
        out.append(f'<polyline points="{pts}" fill="none" stroke="{colour}" stroke-opacity="0.35" stroke-width="0.7"/>')
    by_ep = defaultdict(list)
    for r in runs:
        for p in r["curve"]:
            by_ep[p["episode"]].append(p["score"])
    med = sorted((e, statistics.median(v)) for e, v in by_ep.items() if len(v) == len(runs))
    pts = " ".join(f"{sx(e):.1f},{sy(s):.1f}" for e, s in med)
    out.append(f'<polyline points="{pts}" fill="none" stroke="{colour}" stroke-width="1.8"/>')
    out.append("</g>")
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("files", nargs="+")
    ap.add_argument("-o", "--out", required=True)
    args = ap.parse_args()
    cells = defaultdict(list)
    for f in args.files:
        for line in open(f):
            d = json.loads(line)
            if d.get("curve"):
                cells[(d["env"], d["algo"], d["episodes"])].append(d)
    # Per (env, algo) the largest budget that has curves.
    chosen = {}
    for (env, algo, episodes), runs in cells.items():
        if (env, algo) not in chosen or episodes > chosen[(env, algo)][0]:
            chosen[(env, algo)] = (episodes, runs)
    svg = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{3 * W}" height="{3 * H}" font-family="sans-serif">',
           f'<rect width="{3 * W}" height="{3 * H}" fill="white"/>']
    for i, env in enumerate(ENVS):
        for j, algo in enumerate(ALGOS):
            episodes, runs = chosen.get((env, algo), (0, []))
            variant = f" ({runs[0]['variant']})" if runs and runs[0].get("variant", "paper") != "paper" else ""
            title = f"{algo.upper()} {env}{variant}: {len(runs)} seeds × {episodes:,} episodes" if runs else f"{algo.upper()} {env}"
            svg += panel(j * W, i * H, runs, title)
    svg.append("</svg>")
    open(args.out, "w").write("\n".join(svg) + "\n")


if __name__ == "__main__":
    main()
