"""``hslam`` command line: parses, shows progress, prints results, and turns
every known error into one clear line (exit status 2) instead of a traceback.

Each subcommand lives in its own module with ``register(subparsers)``; heavy
imports happen inside the subcommand's function so ``hslam --help`` is quick.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import logging
import os
import signal
import sys
import threading

from ..errors import HslamError

# numba colours its error messages with colorama, whose init() registers an exit handler that writes a
# colour reset (ESC[0m) to a terminal: every command ended with one on its own line. hslam's messages are
# its own; set before numba is first imported (the kernels are imported lazily, by the subcommands).
os.environ.setdefault("NUMBA_DISABLE_ERROR_MESSAGE_HIGHLIGHTING", "1")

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
    parser.subcommands = sub.choices  # name -> its parser, for errors in its own usage
    return parser


class Terminated(KeyboardInterrupt):
    """SIGTERM (``kill``, a batch system's time limit): unwinds like Ctrl-C, so a run leaves what Ctrl-C
    leaves (no output folder it created, or its ``.incomplete`` marker), then exits with 128 + 15."""


def _raise_terminated(signum, frame):
    raise Terminated()


@contextlib.contextmanager
def _sigterm_unwinds():
    """SIGTERM raises :class:`Terminated` while the command runs (main thread only; the old handler after)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = signal.signal(signal.SIGTERM, _raise_terminated)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old)


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args, extra = parser.parse_known_args(argv)
    if extra:  # in the subcommand's usage, not the top level's
        parser.subcommands[args.command].error(f"unrecognized arguments: {' '.join(extra)}")
    args.command_line = ["hslam", *(sys.argv[1:] if argv is None else argv)]  # for run.json
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.WARNING,
                        format="hslam: %(levelname)s: %(message)s")
    try:
        with _sigterm_unwinds():
            return int(args.func(args) or 0)
    except Terminated:
        print("hslam: terminated", file=sys.stderr)
        return 128 + signal.SIGTERM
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


def entry() -> int:
    """The ``hslam`` command (console script and ``python -m hslam``): :func:`main`, then a Ctrl-C or SIGTERM
    while the interpreter shuts down (after the results are printed, every output written and closed)
    ends the process at once with the command's own status, not by the signal (-2) with no message."""
    code = main()
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, lambda *_: os._exit(code))
    return code


if __name__ == "__main__":  # pragma: no cover
    sys.exit(entry())
