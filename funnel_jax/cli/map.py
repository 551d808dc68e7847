"""Plot maps of a sweep dataset over two swept parameters: funnel violated, first-violation and divergence times.

example:
  funnel-jax map results/paper_gains --x k1 --y k2 --mark 8,39.5 --out results/paper_gains.png
  funnel-jax map results/realistic_gains --x k1 --y k2 --probability --out results/realistic_gains.png
  funnel-jax map results/initial_conditions_refined --x x0 --y y0 --linear --out results/initial_conditions_refined.png

A refined dataset (a sweep with a [refine] table) is drawn on its finest grid: every point takes its
run's class, or the class of the unsplit cell around it; the time panels draw each run at its level.
"""
from __future__ import annotations

import argparse
import math
import pathlib

from funnel_jax.cli.common import UsageError

HELP = "violation / first-violation-time / divergence-time maps of a sweep dataset (PNG)"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("dataset", help="sweep dataset directory")
    p.add_argument("--x", default="k1", help="swept column on the x axis (default k1)")
    p.add_argument("--y", default="k2", help="swept column on the y axis (default k2)")
    p.add_argument("--mark", help="point to mark, e.g. 8,39.5")
    p.add_argument("--linear", action="store_true", help="linear axes (default logarithmic)")
    p.add_argument("--out", required=True, help="image path (PNG; .pdf and .svg work too)")
    p.add_argument("--probability", action="store_true",
                   help="P(violation), P(divergence), P(converged) over the other swept columns (e.g. seed), "
                        "with Wilson 95 %% intervals (funnel_jax.analysis.probability)")


def _mark(text: str | None) -> tuple[float, float] | None:
    if text is None:
        return None
    try:
        vals = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise UsageError(f"--mark {text!r}: expected two numbers X,Y, e.g. 8,39.5") from None
    if len(vals) != 2 or not all(math.isfinite(v) for v in vals):
        raise UsageError(f"--mark {text!r}: expected two finite numbers X,Y, e.g. 8,39.5")
    return vals


def _formats() -> tuple[str, ...]:
    from funnel_jax.analysis.plots import plt

    return tuple("." + k for k in plt.figure().canvas.get_supported_filetypes())


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from funnel_jax.analysis import fig_gain_maps, load_dataset
    from funnel_jax.analysis.plots import plt
    from funnel_jax.sim.preflight import check_input_dir, check_output_file
    from funnel_jax.sweep.integrity import read_manifest

    if args.x == args.y:
        raise UsageError(f"--x and --y are both {args.x!r}: a map needs two different swept columns")
    mark = _mark(args.mark)
    check_input_dir(args.dataset, "dataset")
    check_output_file(args.out, "--out", _formats())
    plt.close("all")
    manifest = read_manifest(pathlib.Path(args.dataset))
    if manifest is None:
        raise UsageError(f"{args.dataset}: no _manifest.json; not a funnel-jax sweep dataset")
    try:
        df = load_dataset(args.dataset)
    except FileNotFoundError as e:
        raise UsageError(str(e)) from None
    swept = list(manifest.get("columns", []))
    for flag, c in (("--x", args.x), ("--y", args.y)):
        if c not in swept:
            raise UsageError(
                f"{flag} {c!r} is not a swept column of {args.dataset} (swept: {', '.join(swept) or 'none'})")
        v = df[c].to_numpy(float)
        if len(np.unique(v)) < 2:
            raise UsageError(f"{flag} {c!r} takes a single value in {args.dataset}; a map needs at least two")
        if not args.linear and np.any(v <= 0):
            raise UsageError(f"{flag} {c!r} has values ≤ 0, which a logarithmic axis cannot show; pass --linear")
    spec_name = pathlib.Path(args.dataset).name
    if manifest.get("refine"):  # a refined dataset: drawn on its finest grid, each run at its level
        from funnel_jax.analysis.maps import fig_refined_maps
        from funnel_jax.sweep.refine import Geometry

        geom = Geometry.from_json(manifest["refine"])
        if args.x not in geom.axes or args.y not in geom.axes:
            raise UsageError(f"{args.dataset} is refined over {', '.join(geom.axes)}: --x and --y must be two of "
                             f"those (got {args.x!r}, {args.y!r})")
        if getattr(args, "probability", False):
            raise UsageError(f"--probability: {args.dataset} is a refined dataset, whose cells hold one run per "
                             "slice; probability maps need a grid of repeated runs")
        by = [c for c in swept if c not in geom.axes]
        fig = fig_refined_maps(df, args.x, args.y, geom, by, title=spec_name, mark=mark, log=not args.linear)
    elif getattr(args, "probability", False):
        from funnel_jax.analysis.probability import fig_probability_maps

        fig = fig_probability_maps(df, args.x, args.y, title=f"{spec_name}: {len(df)} runs", mark=mark,
                                   log=not args.linear)
    else:
        fig = fig_gain_maps(df, args.x, args.y, title=f"{spec_name}: {len(df)} runs", mark=mark, log=not args.linear)
    pathlib.Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=110)
    print(args.out)
    return 0
