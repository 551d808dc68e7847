"""funnel-jax: simulate, sweep, tune and reproduce the safe robust adaptive funnel controller of an
underactuated marine robot (JAX). `funnel-jax COMMAND --help` shows each command's options and an example."""
from __future__ import annotations

import argparse
import os
import sys

from funnel_jax.cli import map as map_cmd
from funnel_jax.cli import reproduce, simulate, sweep, tune
from funnel_jax.cli.common import UsageError, fail

COMMANDS = {"simulate": simulate, "reproduce": reproduce, "sweep": sweep, "map": map_cmd, "tune": tune}


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="funnel-jax", description=__doc__)
    sub = p.add_subparsers(dest="command", required=True)
    for name, mod in COMMANDS.items():
        sp = sub.add_parser(name, help=mod.HELP, description=mod.__doc__,
                            formatter_class=argparse.RawDescriptionHelpFormatter)
        mod.add_arguments(sp)
        sp.set_defaults(_run=mod.run)
    return p


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    try:
        return args._run(args) or 0
    except UsageError as e:
        return fail(str(e))
    except KeyboardInterrupt:
        print("funnel-jax: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # e.g. `funnel-jax sweep … --dry-run | head`
        sys.stdout = open(os.devnull, "w")
        return 0


if __name__ == "__main__":
    sys.exit(main())
