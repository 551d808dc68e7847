"""Plot maps of a sweep dataset over two swept parameters: funnel violated, first-violation and divergence times.

example:
  funnel-jax map results/paper_gains --x k1 --y k2 --mark 8,39.5 --out results/paper_gains.png
"""
from __future__ import annotations

import argparse
import pathlib

from funnel_jax.cli.common import UsageError

HELP = "violation / first-violation-time / divergence-time maps of a sweep dataset (PNG)"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("dataset", help="sweep dataset directory")
    p.add_argument("--x", default="k1", help="swept column on the x axis (default k1)")
    p.add_argument("--y", default="k2", help="swept column on the y axis (default k2)")
    p.add_argument("--mark", help="point to mark, e.g. 8,39.5")
    p.add_argument("--linear", action="store_true", help="linear axes (default logarithmic)")
    p.add_argument("--out", required=True, help="PNG path")


def run(args: argparse.Namespace) -> int:
    from funnel_jax.analysis import fig_gain_maps, load_dataset

    try:
        df = load_dataset(args.dataset)
    except FileNotFoundError as e:
        raise UsageError(str(e)) from None
    for c in (args.x, args.y):
        if c not in df.columns:
            raise UsageError(f"column {c!r} is not in {args.dataset}")
    mark = tuple(float(v) for v in args.mark.split(",")) if args.mark else None
    spec_name = pathlib.Path(args.dataset).name
    fig = fig_gain_maps(df, args.x, args.y, title=f"{spec_name}: {len(df)} runs", mark=mark, log=not args.linear)
    pathlib.Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=110)
    print(args.out)
    return 0
