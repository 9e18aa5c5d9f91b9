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
    "halfcar.cli.events",
    "halfcar.cli.estimate",
]


class UserError(Exception):
    """An error in what the user gave us; printed without a traceback."""


def version() -> str:
    """The installed halfcar version (from the package metadata)."""
    from importlib.metadata import PackageNotFoundError
    from importlib.metadata import version as _v

    try:
        return _v("halfcar")
    except PackageNotFoundError:  # pragma: no cover - run from a source tree
        return "unknown (not installed)"


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="halfcar",
        description="Half-car suspension simulation, estimation, model-vs-measurement and tuning.",
    )
    parser.add_argument("--version", action="version", version=f"halfcar {version()}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name in SUBCOMMANDS:
        importlib.import_module(name).register(sub)
    return parser


def describe_os_error(exc: OSError) -> str:
    """One line for an environment fault: what went wrong and where."""
    import errno

    what = {errno.ENOSPC: "no space left on the device",
            errno.EDQUOT: "disk quota exceeded",
            errno.EROFS: "read-only file system",
            errno.EACCES: "permission denied",
            errno.EPERM: "operation not permitted",
            errno.EISDIR: "is a folder, not a file",
            errno.ENOTDIR: "a part of the path is not a folder",
            errno.ENOENT: "no such file or folder",
            errno.ENAMETOOLONG: "file name too long",
            errno.EEXIST: "exists already"}.get(exc.errno, exc.strerror or type(exc).__name__)
    where = [str(f) for f in (exc.filename, exc.filename2) if f is not None]
    return f"{what}: {' -> '.join(where)}" if where else f"{what} ({exc})"


def main(argv: list[str] | None = None) -> int:
    from .. import outputs

    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        with outputs.session():
            return int(args.func(args) or 0)
    except (UserError, ValueError, FileNotFoundError, TimeoutError) as exc:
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
    except OSError as exc:  # permissions, missing folders, a full disk: the user's to fix
        print(f"halfcar {args.command}: error: {describe_os_error(exc)}", file=sys.stderr)
        return 1
    except MemoryError:
        print(f"halfcar {args.command}: error: out of memory; ask for less (shorter span, "
              "lower rate, fewer runs) or lower HALFCAR_MEMORY_BUDGET so such requests are "
              "refused before they start", file=sys.stderr)
        return 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
