"""The ``halfcar`` command: one entry point, one module per subcommand.

Each module in :data:`SUBCOMMANDS` defines ``register(subparsers)`` that adds
its parser and sets ``func`` to a callable taking the parsed arguments and
returning an exit code.
"""

from __future__ import annotations

import argparse
import importlib
import sys

SUBCOMMANDS = [
    "halfcar.cli.demo",
    "halfcar.cli.simulate",
    "halfcar.cli.bag",
    "halfcar.cli.importer",
    "halfcar.cli.doe",
    "halfcar.cli.fit",
    "halfcar.cli.compare",
    "halfcar.cli.diagnose",
    "halfcar.cli.lab",
    "halfcar.cli.estimate",
]


class UserError(Exception):
    """An error in what the user gave us; printed without a traceback."""


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="halfcar",
        description="Half-car suspension simulation, estimation, model-vs-measurement and tuning.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name in SUBCOMMANDS:
        importlib.import_module(name).register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except (UserError, ValueError, FileNotFoundError) as exc:
        print(f"halfcar {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"halfcar {args.command}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        # The reader went away (`halfcar bag info | head`): stop quietly, as Unix tools do
        # (Python's recipe: point stdout at devnull so the exit-time flush cannot fail).
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
