"""One rule for everything a command writes: checked first, never over an input, whole or absent.

Every ``halfcar`` command that writes a file, a folder or a bag goes through :func:`claim`:

* **Checked before any work.** An output that exists is refused unless ``force`` (the CLI's
  ``--force``); the message says so in CLI words.
* **Never an input.** An output that *is*, *contains* or *lies inside* one of the command's
  inputs (symlinks resolved) is refused always, ``--force`` or not: ``bag convert a a``,
  ``fit -o BAG/metadata.yaml``, ``import raw.csv -o DIR`` with ``raw.csv`` in ``DIR``.
* **Whole or absent.** :meth:`Claim.stage` hands out a temporary sibling (``.NAME.partial-PID``)
  and renames it into place only when the block ends without an error; an interrupted or failed
  run leaves the old output (or nothing) and removes its partial.
* **One writer.** A lock (``flock`` on ``.NAME.lock`` beside the output) is held from the check
  to the rename: a second concurrent run on the same output is refused, not interleaved.
* **Only what we wrote is replaced.** ``--force`` replaces a file, an empty folder, a rosbag2
  folder (also one whose recorder died before writing metadata) or a folder a halfcar command
  wrote (it carries :data:`MARKER`); any other folder is refused, so a wrong ``--out`` can never
  delete someone's data.

Example::

    with claim([args.csv], inputs=[args.scenario], force=args.force) as c:
        result = expensive_work()
        with c.stage(args.csv) as tmp:
            result.to_csv(tmp)
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import os
import shutil
from pathlib import Path

#: File written into every output folder a halfcar command creates (so --force may replace it).
MARKER = ".halfcar-output"
_BAG_SUFFIXES = (".db3", ".mcap", ".db3-journal", ".db3-wal", ".db3-shm", ".yaml")


class OutputError(ValueError):
    """An output that may not be written as asked; the message names it and says why."""


def _resolved(p) -> Path:
    return Path(os.path.abspath(Path(p).expanduser())).resolve()


def _inside(a: Path, b: Path) -> bool:
    """``a`` is ``b`` or lies inside it."""
    return a == b or b in a.parents


def is_bag_dir(path: Path) -> bool:
    """A rosbag2 folder: has metadata.yaml, or holds only storage files (a dead recording)."""
    if not path.is_dir():
        return False
    if (path / "metadata.yaml").is_file():
        return True
    entries = list(path.iterdir())
    return bool(entries) and all(e.is_file() and e.name.endswith(_BAG_SUFFIXES)
                                 for e in entries)


def _replaceable(path: Path) -> str | None:
    """Why ``--force`` may not replace ``path`` (None: it may)."""
    if path.is_symlink() or path.is_file():
        return None
    if path.is_dir():
        if not any(path.iterdir()) or (path / MARKER).exists() or is_bag_dir(path):
            return None
        return (f"{path} is a folder that halfcar did not write (not a rosbag2 directory, no "
                f"{MARKER} in it); refusing to replace it even with --force: choose another "
                "output or remove it yourself")
    return f"{path} exists and is neither a file nor a folder"


def is_stream(path) -> bool:
    """A pipe, terminal or device (``/dev/stdout``): written in place, never staged or locked."""
    import stat

    try:
        mode = os.stat(path).st_mode
    except OSError:
        return False
    return not (stat.S_ISREG(mode) or stat.S_ISDIR(mode))


def check_output(path, inputs=(), force: bool = False) -> Path:
    """Refuse ``path`` if it is, contains or lies in an input, or exists without ``force``."""
    path = Path(path)
    if is_stream(path):
        return path  # `--csv /dev/stdout | head`: a stream holds nothing to lose
    if path.name in ("", ".", ".."):
        raise OutputError(f"output {str(path)!r} names no file or folder")
    rp = _resolved(path)
    for inp in inputs:
        if inp is None or str(inp) == "--sim":
            continue
        ri = _resolved(inp)
        same = False
        with contextlib.suppress(OSError):
            same = path.exists() and Path(inp).exists() and os.path.samefile(path, inp)
        if same or rp == ri:
            raise OutputError(f"output {path} is one of the inputs ({inp}); refusing to write "
                              "over it (even with --force)")
        if _inside(ri, rp):
            raise OutputError(f"output {path} contains the input {inp}; refusing to replace it "
                              "(even with --force)")
        if _inside(rp, ri):
            raise OutputError(f"output {path} lies inside the input {inp}; refusing to write "
                              "there (even with --force)")
    if path.is_dir() and not path.is_symlink() and not any(path.iterdir()):
        return path  # an empty folder holds nothing to lose
    if path.exists() or path.is_symlink():
        if not force:
            raise OutputError(f"{path} exists; not overwriting it (use --force to replace it)")
        why = _replaceable(path)
        if why:
            raise OutputError(why)
    return path


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path)
    elif path.exists() or path.is_symlink():
        path.unlink()


def _lock(path: Path):
    """Take ``.NAME.lock`` beside ``path`` (non-blocking); returns the open fd."""
    lock = path.parent / f".{path.name}.lock"
    while True:
        fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            os.close(fd)
            if exc.errno in (errno.EAGAIN, errno.EACCES):
                raise OutputError(f"{path} is being written by another halfcar run (lock "
                                  f"{lock} is held); wait for it to finish or choose another "
                                  "output") from None
            raise
        try:  # the holder before us may have unlinked the file we opened: lock the live one
            if os.fstat(fd).st_ino == os.stat(lock).st_ino:
                return fd, lock
        except FileNotFoundError:
            pass
        os.close(fd)


class Claim:
    """Checked, locked outputs of one command run (see :func:`claim`)."""

    def __init__(self, outputs, inputs=(), force: bool = False):
        self.outputs = [Path(o) for o in outputs if o is not None]
        self.inputs = [i for i in inputs if i is not None]
        self.force = force
        self._locks = []
        self._partials: list[Path] = []
        self.written: list[Path] = []

    def __enter__(self):
        seen = set()
        for o in self.outputs:
            r = _resolved(o)
            if r in seen:
                raise OutputError(f"{o} is given as two outputs")
            seen.add(r)
        for o in self.outputs:  # everything checked before anything is created
            check_output(o, self.inputs, self.force)
        try:
            for o in self.outputs:
                if is_stream(o):
                    continue
                o.parent.mkdir(parents=True, exist_ok=True)
                self._locks.append(_lock(o))
            for o in self.outputs:  # checked again under the lock
                check_output(o, self.inputs, self.force)
        except BaseException:
            self._release()
            raise
        return self

    def __exit__(self, *exc):
        for p in self._partials:
            with contextlib.suppress(OSError):
                _remove(p)
        self._release()
        return False

    def _release(self):
        for fd, lock in self._locks:
            with contextlib.suppress(OSError):
                os.unlink(lock)
            os.close(fd)
        self._locks = []

    def partial(self, path) -> Path:
        """The temporary sibling folder ``path`` is staged in."""
        path = Path(path)
        return path.parent / f".{path.name}.partial-{os.getpid()}"

    @contextlib.contextmanager
    def stage(self, path, *, folder: bool = False):
        """Yield a temporary path for ``path``; rename it into place if the block succeeds.

        The temporary path has the final name, inside a hidden sibling folder (so a bag's
        storage file is named as it will be). ``folder=True`` creates it as a folder (with
        :data:`MARKER`) for a report; otherwise it does not exist yet (write a file there, or
        let a bag writer create its folder).
        """
        path = Path(path)
        if _resolved(path) not in {_resolved(o) for o in self.outputs}:
            raise OutputError(f"{path} was not claimed as an output of this command")
        if is_stream(path):
            yield path
            return
        box = self.partial(path)
        _remove(box)
        box.mkdir()
        self._partials.append(box)
        tmp = box / path.name
        if folder:
            tmp.mkdir()
            (tmp / MARKER).write_text("written by a halfcar command; `--force` may replace "
                                      "this folder\n")
        try:
            yield tmp
        except BaseException:
            with contextlib.suppress(OSError):
                _remove(box)
            raise
        if not (tmp.exists() or tmp.is_symlink()):
            raise OutputError(f"{path}: nothing was written")
        self.commit(tmp, path)
        with contextlib.suppress(OSError):
            _remove(box)
        self._partials.remove(box)

    def commit(self, tmp: Path, path: Path) -> None:
        """Put ``tmp`` at ``path``: atomic for a file, a swap for a folder."""
        if tmp.is_dir() and not tmp.is_symlink() and (path.exists() or path.is_symlink()):
            old = path.parent / f".{path.name}.old-{os.getpid()}"
            _remove(old)
            os.rename(path, old)
            os.rename(tmp, path)
            _remove(old)
        elif path.is_dir() and not path.is_symlink():
            _remove(path)  # a folder replaced by a file (checked replaceable)
            os.rename(tmp, path)
        else:
            os.replace(tmp, path)
        self.written.append(path)


def claim(outputs, inputs=(), force: bool = False) -> Claim:
    """Check and lock ``outputs`` (None entries are skipped) before a command does any work.

    Use as a context manager; raises :class:`OutputError` with a CLI message when an output
    exists (and not ``force``), is or touches an input, cannot be replaced, or is locked.
    """
    return Claim(outputs, inputs, force)


_SESSIONS: list[contextlib.ExitStack] = []


@contextlib.contextmanager
def session():
    """Scope of one command run: claims taken with :func:`claim_for_run` end with it."""
    with contextlib.ExitStack() as stack:
        _SESSIONS.append(stack)
        try:
            yield stack
        finally:
            _SESSIONS.pop()


def claim_for_run(outputs, inputs=(), force: bool = False) -> Claim:
    """:func:`claim`, held until the current :func:`session` ends (the CLI's ``main``).

    For commands whose outputs are checked at the top and written at the bottom: no block to
    indent; write each with ``with c.stage(path) as tmp:``.
    """
    import atexit

    c = Claim(outputs, inputs, force)
    c.__enter__()
    if _SESSIONS:
        _SESSIONS[-1].push(c.__exit__)
    else:  # pragma: no cover - called outside the CLI
        atexit.register(c.__exit__, None, None, None)
    return c
