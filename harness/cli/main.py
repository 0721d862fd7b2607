"""``flexarm``: the parser assembled from one module per command group, each registering its own subcommands.

Every command is a short call into the library or the harness. Errors print one line, ``flexarm COMMAND: error:
...``, and exit 2 (set FLEXARM_TRACEBACK=1 to see the traceback instead).
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys

from . import output

COMMAND_GROUPS = ("model", "fmus", "runs", "demo", "bench")  # modules of this package with register(commands)


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("flexarm-fmu")
    except PackageNotFoundError:  # run from a checkout that is not installed
        return "unknown (not installed)"


class _Parser(argparse.ArgumentParser):
    """argparse with its usage errors in one line (the usage is one --help away)."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="flexarm", description="Flexible-arm plant and robust controller as FMI "
                                     "co-simulation FMUs: build, run, batch, regression, benchmarks.")
    parser.add_argument("--version", action="version", version=f"flexarm-fmu {_version()}")
    quiet = _Parser(add_help=False)
    # SUPPRESS: a subcommand's default must not override a --quiet given before the command
    quiet.add_argument("--quiet", action="store_true", default=argparse.SUPPRESS,
                       help="no stage messages or progress bars")
    parser.add_argument("--quiet", action="store_true", help="no stage messages or progress bars")
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    original = commands.add_parser

    def add_parser(name, **kwargs):  # every command takes --quiet
        return original(name, parents=[quiet, *kwargs.pop("parents", [])], **kwargs)

    commands.add_parser = add_parser
    for group in COMMAND_GROUPS:
        importlib.import_module(f".{group}", __package__).register(commands)
    return parser


def main(argv=None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(sys.argv[1:] if argv is None else list(argv))
    except SystemExit as exc:  # argparse's usage errors (exit 2), --help and --version (exit 0)
        return exc.code if isinstance(exc.code, int) else 2
    output.configure(args.quiet)
    try:
        return args.func(args)
    except BrokenPipeError:  # the reader went away (flexarm ... | head): nothing more to say
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    except KeyboardInterrupt:
        print(f"flexarm {args.command}: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # noqa: BLE001 — a command line shows one line, not a traceback
        if os.environ.get("FLEXARM_TRACEBACK"):
            raise
        text = " ".join(str(exc).split()) or type(exc).__name__
        print(f"flexarm {args.command}: error: {text}", file=sys.stderr)
        return 2
