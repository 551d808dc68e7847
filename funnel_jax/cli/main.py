"""funnel-jax: simulate, sweep, tune and reproduce the safe robust adaptive funnel controller of an
underactuated marine robot (JAX). `funnel-jax COMMAND --help` shows each command's options and an example."""
from __future__ import annotations

import argparse
import os
import sys

from funnel_jax.cli import map as map_cmd
from funnel_jax.cli import bench, reproduce, simulate, sweep, tune
from funnel_jax.cli.common import UsageError, fail
from funnel_jax.cli.errors import internal_error

COMMANDS = {"simulate": simulate, "reproduce": reproduce, "sweep": sweep, "map": map_cmd, "tune": tune, "bench": bench}


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="funnel-jax", description=__doc__)
    p.add_argument("--cpu-devices", type=int, default=None, metavar="N",
                   help="host devices a batch is split over on a CPU (default: one per core)")
    sub = p.add_subparsers(dest="command", required=True)
    for name, mod in COMMANDS.items():
        sp = sub.add_parser(name, help=mod.HELP, description=mod.__doc__,
                            formatter_class=argparse.RawDescriptionHelpFormatter)
        mod.add_arguments(sp)
        sp.set_defaults(_run=mod.run)
    return p


def main(argv: list[str] | None = None) -> int:
    """Run one command; bad input → exit 2 with a named error, an internal error → exit 1 (cli.errors)."""
    from funnel_jax.sim.preflight import PreflightError
    from funnel_jax.sweep.integrity import DatasetError
    from funnel_jax.sweep.spec import SpecError
    from funnel_jax.sim.validate import ParamError

    args = parser().parse_args(argv)
    try:
        if args.cpu_devices is not None and args.cpu_devices < 1:
            raise UsageError(f"--cpu-devices {args.cpu_devices}: must be ≥ 1")
        from funnel_jax.sim.devices import use_cpu_devices

        use_cpu_devices(args.cpu_devices)  # before any JAX computation; no-op if JAX is already running
        return args._run(args) or 0
    except (UsageError, PreflightError, DatasetError, SpecError, ParamError) as e:
        return fail(str(e))
    except KeyboardInterrupt:
        print("funnel-jax: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # e.g. `funnel-jax sweep … --dry-run | head`
        sys.stdout = open(os.devnull, "w")
        return 0
    except Exception as e:  # a bug or an environment failure: one line, the traceback saved to a file
        return internal_error(e, argv)


if __name__ == "__main__":
    sys.exit(main())
