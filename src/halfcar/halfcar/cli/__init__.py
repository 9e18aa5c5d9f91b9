"""The ``halfcar`` command: one entry point, one module per subcommand.

Each module in :data:`SUBCOMMANDS` defines ``register(subparsers)`` that adds
its parser and sets ``func`` to a callable taking the parsed arguments and
returning an exit code. Only the module of the command being run is imported
(``halfcar --help`` and ``halfcar --version`` import none: numpy and scipy are not
loaded for them); the others appear in the help with their one-line summary.
"""

from __future__ import annotations

import argparse
import importlib
import sys

#: command -> (module, the one-line summary ``halfcar --help`` shows; the module's own
#: ``add_parser(help=...)`` says the same, a test keeps them equal)
SUBCOMMANDS = {
    "demo": ("halfcar.cli.demo", "run the end-to-end demo and write its report"),
    "simulate": ("halfcar.cli.simulate", "simulate the half-car over a road and print peaks"),
    "bag": ("halfcar.cli.bag", "inspect, record, play and convert rosbag2 files"),
    "import": ("halfcar.cli.importer", "convert a phone IMU log to a rosbag2 (vehicle frame)"),
    "doe": ("halfcar.cli.doe", "DOE + regression + desirability optimisation (paper Table 4)"),
    "fit": ("halfcar.cli.fit", "calibrate the model to measured drives (least squares)"),
    "compare": ("halfcar.cli.compare", "compare the model with a measured drive (report)"),
    "diagnose": ("halfcar.cli.diagnose", "name the physical effect the model is missing"),
    "lab": ("halfcar.cli.lab", "the model-improvement loop: diagnose, add effect, refit"),
    "events": ("halfcar.cli.events",
               "find the road events (bumps, potholes...) in a recording"),
    "estimate": ("halfcar.cli.estimate", "run the estimator offline on a bag (CSV + plot)"),
}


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


def _command_in(argv) -> str | None:
    """The subcommand named in ``argv`` (its first word that is not an option), if any."""
    for word in argv:
        if not word.startswith("-"):
            return word if word in SUBCOMMANDS else None
    return None


def build_parser(argv: list[str] | None = None) -> argparse.ArgumentParser:
    """The parser; with ``argv``, only the command it names is built in full."""
    parser = argparse.ArgumentParser(
        prog="halfcar",
        description="Half-car suspension simulation, estimation, model-vs-measurement and tuning.",
    )
    parser.add_argument("--version", action="version", version=f"halfcar {version()}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    chosen = None if argv is None else _command_in(argv)
    for name, (module, summary) in SUBCOMMANDS.items():
        if argv is None or name == chosen:
            importlib.import_module(module).register(sub)
        else:
            sub.add_parser(name, help=summary)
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
    from halfcar.common import outputs

    argv = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser(argv)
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
