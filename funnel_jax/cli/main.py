"""funnel-jax: simulate, sweep, tune and reproduce the safe robust adaptive funnel controller of an
underactuated marine robot (JAX). `funnel-jax COMMAND --help` shows each command's options and an example.

Module-qualified components (--controller mylaws:pd) are imported from the current folder too,
as `python -m` does."""
from __future__ import annotations

import argparse
import errno
import os
import sys

# Only argparse and the commands' option definitions load before the arguments are parsed: --help and
# argument errors never import JAX (each command imports what it computes with inside its run).
from funnel_jax.cli import bench, reproduce, simulate, study, sweep, tune
from funnel_jax.cli import map as map_cmd
from funnel_jax.cli.common import UsageError, fail

COMMANDS = {"simulate": simulate, "reproduce": reproduce, "sweep": sweep, "map": map_cmd, "tune": tune,
            "bench": bench, "study": study}

# Errors of the environment, not of the program, that a file write meets: a named error (exit 1), no traceback.
WRITE_ERRNOS = {errno.ENOSPC, errno.EIO, errno.EDQUOT, errno.EROFS, errno.EFBIG}


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="funnel-jax", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--cpu-devices", type=int, default=None, metavar="N",
                   help="host devices a batch is split over on a CPU (default: one per core; at most the "
                        "number of cores)")
    sub = p.add_subparsers(dest="command", required=True)
    for name, mod in COMMANDS.items():
        sp = sub.add_parser(name, help=mod.HELP, description=mod.__doc__,
                            formatter_class=argparse.RawDescriptionHelpFormatter)
        mod.add_arguments(sp)
        sp.set_defaults(_run=mod.run)
    return p


def use_current_folder() -> None:
    """Put the current folder on sys.path (last), as `python -m` does (first): plug-in modules next to the user."""
    here = os.getcwd()
    if "" not in sys.path and here not in sys.path:
        sys.path.append(here)


def _plugin_hint(msg: str) -> str:
    if "cannot import module" in msg:
        return (msg + f" — funnel-jax imports plug-in modules from the current folder ({os.getcwd()}) and from "
                "PYTHONPATH; run it next to the module's file or add its folder to PYTHONPATH")
    return msg


def main(argv: list[str] | None = None) -> int:
    """Run one command; bad input → exit 2 with a named error, an internal error → exit 1 (cli.errors)."""
    args = parser().parse_args(argv)
    use_current_folder()
    from funnel_jax.cli.errors import internal_error
    from funnel_jax.sim.io import WriteError
    from funnel_jax.sim.preflight import PreflightError
    from funnel_jax.sim.validate import ParamError
    from funnel_jax.sweep.integrity import DatasetError
    from funnel_jax.sweep.spec import SpecError

    try:
        if args.cpu_devices is not None:
            from funnel_jax.sim.preflight import check_cpu_devices

            check_cpu_devices(args.cpu_devices, "--cpu-devices")
        from funnel_jax.sim.devices import use_cpu_devices

        use_cpu_devices(args.cpu_devices)  # before any JAX computation; no-op if JAX is already running
        return args._run(args) or 0
    except (UsageError, PreflightError, DatasetError, SpecError, ParamError) as e:
        return fail(_plugin_hint(str(e)))
    except WriteError as e:  # disk full, quota, I/O error: which file, and what is kept
        return fail(str(e), 1)
    except KeyboardInterrupt:
        print("funnel-jax: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # e.g. `funnel-jax sweep … --dry-run | head`
        sys.stdout = open(os.devnull, "w")
        return 0
    except OSError as e:
        if e.errno in WRITE_ERRNOS:
            where = f" ({e.filename})" if e.filename else ""
            return fail(f"cannot write{where}: {e.strerror or e}; free space (or fix the file system) and run again", 1)
        return internal_error(e, argv)
    except Exception as e:  # a bug or an environment failure: one line, the traceback saved to a file
        return internal_error(e, argv)


if __name__ == "__main__":
    sys.exit(main())
