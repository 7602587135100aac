"""Files: atomic writes (a crash or Ctrl-C never leaves a half-written output), reading a
text or YAML file with one-line errors, the package's data folder, and saving figures.

Every output of nestedtag goes through :func:`atomic_path` or :func:`atomic_open`; every
YAML input through :func:`load_yaml`; every figure through :func:`save_figure`.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path

__all__ = ["DATA_DIR", "atomic_path", "atomic_open", "atomic_write_bytes", "atomic_write_text", "read_text",
           "load_yaml", "pyplot", "save_figure", "check_output_file", "check_output_dir", "remove_temp_files",
           "json_text"]

DATA_DIR = Path(__file__).resolve().parent / "data"
"""What the package ships: the default camera, the bundled verifier and its model card."""


def _umask() -> int:
    umask = os.umask(0)
    os.umask(umask)
    return umask


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike, suffix: str = "", keep_partial: bool = False):
    """Yield a temporary path beside ``path``; rename it over ``path`` on success.

    For writers that want a file name (matplotlib, cv2.imwrite, torch.save). The temporary
    keeps ``suffix`` (or the target's) so such writers pick the right format.
    keep_partial: rename also when the block raises (a stream of whole records, such as
    JSONL cut short by Ctrl-C, is worth keeping); otherwise the temporary is removed.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    # the writer's pid in the name: remove_temp_files leaves a live process's temporaries alone
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.pid{os.getpid()}.", suffix=suffix or path.suffix, dir=path.parent)
    os.close(fd)
    mode = 0o666 & ~_umask()  # mkstemp makes 0600; give the file normal permissions
    try:
        yield Path(tmp)
    except BaseException:
        if keep_partial and os.path.exists(tmp):
            os.chmod(tmp, mode)
            os.replace(tmp, path)
        else:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(tmp)
        raise
    os.chmod(tmp, mode)
    os.replace(tmp, path)


@contextlib.contextmanager
def atomic_open(path: str | os.PathLike, mode: str = "w", keep_partial: bool = False):
    """``open`` for writing through :func:`atomic_path`: the target appears whole, or not at all
    (or, with keep_partial, with every record written before an interruption)."""
    with atomic_path(path, keep_partial=keep_partial) as tmp:
        with open(tmp, mode) as f:
            try:
                yield f
            finally:
                f.flush()
                os.fsync(f.fileno())


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    with atomic_open(path, "wb") as f:
        f.write(data)


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    atomic_write_bytes(path, text.encode("utf-8"))


def _writable_ancestor(path: Path, flag: str, error: type[Exception]) -> None:
    """The nearest existing ancestor of ``path`` must be a folder we may write into."""
    parent = path.parent
    while not parent.exists():
        if parent == parent.parent:
            break
        parent = parent.parent
    if not parent.is_dir():
        raise error(f"{flag} {path}: {parent} is a file, not a folder; choose a path in a folder")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise error(f"{flag} {path}: {parent} is not writable (read-only or another user's); choose another place")


def check_output_file(path: str | os.PathLike | None, flag: str) -> None:
    """Before any work: ``path`` can be written as a file (ConfigError naming ``flag`` otherwise).
    Nothing is created."""
    from .errors import ConfigError

    if path is None:
        return
    path = Path(path)
    if path.is_dir():
        raise ConfigError(f"{flag} {path} is a folder; give a file name inside it")
    if path.exists() and not os.access(path, os.W_OK):
        raise ConfigError(f"{flag} {path} exists and is not writable")
    _writable_ancestor(path, flag, ConfigError)


def check_output_dir(path: str | os.PathLike | None, flag: str) -> None:
    """Before any work: ``path`` is, or can be made, a writable folder. Nothing is created."""
    from .errors import ConfigError

    if path is None:
        return
    path = Path(path)
    if path.exists():
        if not path.is_dir():
            raise ConfigError(f"{flag} {path} is a file; give a folder")
        if not os.access(path, os.W_OK | os.X_OK):
            raise ConfigError(f"{flag} {path} is not writable (read-only or another user's); choose another folder")
        return
    _writable_ancestor(path, flag, ConfigError)


def remove_temp_files(folder: str | os.PathLike) -> int:
    """Remove what :func:`atomic_path` leaves when a process is killed (``.NAME.pidPID.XXXXXXXX.SUFFIX``)
    in ``folder``; returns how many. Resumable jobs call it when they start. A temporary whose
    writer is still running is left alone: two shards of one dataset build into the same folder
    at once (``--shard 0/2`` and ``1/2``), and the one that starts second must not delete the
    file the first is writing (it did: the first died in its rename)."""
    folder = Path(folder)
    n = 0
    if folder.is_dir():
        for p in folder.iterdir():
            if p.name.startswith(".") and p.is_file() and p.name.count(".") >= 3 and not _writer_alive(p.name):
                with contextlib.suppress(OSError):
                    p.unlink()
                    n += 1
    return n


def _writer_alive(name: str) -> bool:
    """Whether the process named in a temporary's name (``.NAME.pidPID.XXXXXXXX.SUFFIX``) is
    running on this machine. Names without a pid (older versions) are a dead writer's."""
    pid = next((int(x[3:]) for x in reversed(name.split(".")) if x.startswith("pid") and x[3:].isdigit()), None)
    if pid is None or pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's process, alive
        return True
    return True


def read_text(path: str | os.PathLike, error: type[Exception], what: str, hint: str) -> str:
    """The file's text, or ``error`` with one line: what could not be read, why, and ``hint``."""
    path = Path(path)
    try:
        return path.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise error(f"{path} is not a text file (not UTF-8); {hint}") from None
    except OSError as exc:
        raise error(f"can't read {what} {path}: {exc.strerror or exc}; {hint}") from None


def load_yaml(path: str | os.PathLike, error: type[Exception], what: str, hint: str, text: str | None = None):
    """Parse a YAML file with ``yaml.safe_load`` (never code execution); ``error`` on any failure."""
    import yaml

    if text is None:
        text = read_text(path, error, what, hint)
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise error(f"{path} is not valid YAML: {str(exc).splitlines()[0]}") from None


def pyplot():
    """matplotlib.pyplot on the Agg backend (files only: no display is needed or opened)."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig, path: str | os.PathLike, **savefig_kw) -> Path:
    """Write a matplotlib figure atomically (format from the suffix, or ``format=``) and close it."""
    import matplotlib.pyplot as plt

    try:
        with atomic_path(path) as tmp:
            fig.savefig(tmp, **savefig_kw)
    finally:
        plt.close(fig)
    return Path(path)


def _plain(x):
    """numpy scalars and arrays to Python; inf and NaN (a ratio of nothing) to None."""
    import math

    if isinstance(x, dict):
        return {str(k): _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    if hasattr(x, "tolist"):  # numpy
        return _plain(x.tolist())
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def json_text(obj) -> str:
    """Strict JSON (RFC 8259: no NaN or Infinity tokens) of results made of dicts, lists, numbers
    and numpy values: what ``--json`` prints, so ``jq`` and every JSON parser read it."""
    import json

    return json.dumps(_plain(obj), allow_nan=False)
