"""``--scheduler`` / ``--workers``: the one wording of the options that pick an executor."""

from __future__ import annotations


def add_executor_arguments(p) -> None:
    """Add ``--scheduler ADDRESS`` and ``--workers N`` (halfcar.common.executor) to a parser."""
    p.add_argument("--scheduler", metavar="ADDRESS",
                   help="run on this Dask scheduler (tcp://host:8786; docs/scale.md); "
                        "default: in this process")
    p.add_argument("--workers", type=int, metavar="N",
                   help="run on a local Dask cluster of N worker processes (this machine)")


def executor_from_args(args):
    """The executor the options ask for (serial when neither is given); a context manager."""
    from halfcar.common.executor import make_executor

    return make_executor(getattr(args, "scheduler", None), getattr(args, "workers", None))
