"""``hslam`` command line: parses, shows progress, prints results, and turns
every known error into one clear line (exit status 2) instead of a traceback.

Each subcommand lives in its own module with ``register(subparsers)``; heavy
imports happen inside the subcommand's function so ``hslam --help`` is quick.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import sys

from ..errors import HslamError

# Subcommand name -> module (written out, in the order ``--help`` lists them).
SUBCOMMANDS = {
    "run": "hslam.cli.run",
    "demo": "hslam.cli.demo",
    "map": "hslam.cli.map",
    "info": "hslam.cli.info",
    "eval": "hslam.cli.eval",
    "sim": "hslam.cli.sim",
    "batch": "hslam.cli.batch",
}


def build_parser() -> argparse.ArgumentParser:
    from .. import __version__

    parser = argparse.ArgumentParser(prog="hslam", description="Hierarchical submap SLAM for 2D laser logs.")
    parser.add_argument("--version", action="version", version=f"hslam {__version__}")
    parser.add_argument("-v", "--verbose", action="store_true", help="log debug messages")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, module in SUBCOMMANDS.items():
        importlib.import_module(module).register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    args.command_line = ["hslam", *(sys.argv[1:] if argv is None else argv)]  # for run.json
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.WARNING,
                        format="hslam: %(levelname)s: %(message)s")
    try:
        return int(args.func(args) or 0)
    except HslamError as e:
        print(f"hslam: error: {e}", file=sys.stderr)
        return 2
    except FileNotFoundError as e:
        print(f"hslam: error: {e.filename}: no such file", file=sys.stderr)
        return 2
    except (IsADirectoryError, PermissionError) as e:
        print(f"hslam: error: {e.filename}: {e.strerror}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("hslam: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # stdout closed early (``hslam ... | head``): stop quietly, as Unix tools do
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # no second error at exit's flush
        return 141


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
