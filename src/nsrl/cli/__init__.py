"""The ``nsrl`` command line. Each sub-command lives in its own module of this package.

A command module defines ``register(subparsers)``, which adds its parser and sets
``func`` to a callable taking the parsed arguments and returning an exit status. Errors
caused by bad input (:class:`nsrl.errors.UserInputError`) become a one-line message on
stderr and exit status 2, never a traceback. Compiled JAX programs persist between runs
(:mod:`nsrl.compile_cache`; ``NSRL_COMPILE_CACHE=0`` turns that off).
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys

from nsrl.compile_cache import enable as enable_compile_cache
from nsrl.errors import UserInputError

# One module per sub-command, in the order `nsrl --help` lists them.
COMMAND_MODULES = [
    "nsrl.cli.train_cmd",
    "nsrl.cli.eval_cmd",
    "nsrl.cli.comm_cmd",
    "nsrl.cli.synth_comm_cmd",
    "nsrl.cli.show_cmd",
    "nsrl.cli.edit_cmd",
    "nsrl.cli.rollout_cmd",
    "nsrl.cli.verify_cmd",
    "nsrl.cli.bench_cmd",
]


class CLIError(UserInputError):
    """A bad command-line argument."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, exit status 2
        self.exit(2, f"{self.prog}: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="nsrl", description="Neurosymbolic learning of programmatic policies.")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    enable_compile_cache()
    try:
        status = int(args.func(args) or 0)
        sys.stdout.flush()  # a closed pipe shows here, not in Python's exit-time flush
        return status
    except UserInputError as exc:
        print(f"nsrl {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"nsrl {args.command}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        # The reader of our output stopped early (``nsrl show … | head``): no traceback, and
        # no second error when Python flushes stdout at exit; 141 is a shell's SIGPIPE status.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141


if __name__ == "__main__":
    sys.exit(main())
