"""Reading the package's files: every failure is one `CheckpointError` naming the file.

A truncated or byte-flipped `.npz` raises `zipfile.BadZipFile`, `zlib.error`, `EOFError` or
`ValueError` from NumPy; a sidecar can be missing or not JSON. Callers get one clear error for
all of them (the CLI prints it and exits 2), and then check the arrays' hash against the sidecar.
"""

from __future__ import annotations

import hashlib
import json
import os
import zipfile
import zlib
from pathlib import Path

import numpy as np

from .errors import CheckpointError

_NPZ_ERRORS = (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile, zlib.error)


def read_npz(path: str | Path, what: str) -> dict[str, np.ndarray]:
    """Every array of an `.npz` file, fully read (so a corrupt member fails here, not later)."""
    path = Path(path)
    if not path.exists():
        raise CheckpointError(f"no {what} file '{path}'")
    try:
        with np.load(path, allow_pickle=False) as data:
            return {k: np.asarray(data[k]) for k in data.files}
    except _NPZ_ERRORS as exc:
        kind = type(exc).__name__
        kind = kind if type(exc).__module__ == "builtins" else f"{type(exc).__module__}.{kind}"
        raise CheckpointError(f"{what} file '{path}' is corrupt or truncated ({kind}: {exc})") from None


def read_settings(path: str | Path, what: str, error: type[Exception]) -> dict:
    """A `.toml` file, or JSON under any other suffix, as a dict; `error` naming `what` and the
    file when it cannot be read, does not parse, or is not a table."""
    import tomllib

    path = Path(path)
    try:
        text = path.read_bytes()
    except OSError as exc:
        raise error(f"cannot read {what} '{path}': {exc.strerror}") from None
    try:
        data = tomllib.loads(text.decode()) if path.suffix.lower() == ".toml" else json.loads(text)
    except (ValueError, UnicodeDecodeError) as exc:
        kind = path.suffix.lstrip(".").upper() or "JSON"
        raise error(f"{what} '{path}' is not valid {kind}: {exc}") from None
    if not isinstance(data, dict):
        raise error(f"{what} '{path}' must hold a table of fields, not a {type(data).__name__}")
    return data


SEAL = "sidecar_sha256"
"""The sidecar key holding the SHA-256 of the sidecar's own other entries."""


def sidecar_digest(info: dict) -> str:
    """SHA-256 of a sidecar's entries other than the seal (canonical JSON: sorted keys)."""
    body = {k: v for k, v in info.items() if k != SEAL}
    return hashlib.sha256(json.dumps(body, sort_keys=True, allow_nan=False).encode()).hexdigest()


def seal(info: dict) -> dict:
    """The sidecar with its seal, so that an edit to any entry is detected on load."""
    return {**{k: v for k, v in info.items() if k != SEAL}, SEAL: sidecar_digest(info)}


def check_seal(info: dict, path: str | Path) -> None:
    """Refuse a sidecar that has no seal or whose entries were edited after it was written."""
    if SEAL not in info:
        raise CheckpointError(f"sidecar '{path}' has no {SEAL} (written by an older version, or edited)")
    if info[SEAL] != sidecar_digest(info):
        raise CheckpointError(f"sidecar '{path}' was edited after it was written (its {SEAL} does not match)")


def read_json(path: str | Path, what: str) -> dict:
    """A JSON object from a sidecar file."""
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise CheckpointError(f"missing {what} '{path}'") from None
    except (OSError, ValueError) as exc:
        raise CheckpointError(f"{what} '{path}' is unreadable or not JSON ({exc})") from None
    if not isinstance(data, dict):
        raise CheckpointError(f"{what} '{path}' is not a JSON object")
    return data


def check_writable(path: str | Path, what: str) -> None:
    """Before any work: `path` (a file to write) can be created, its folder made if need be; one
    `MultiHyRLError` naming `what` otherwise."""
    from .errors import MultiHyRLError

    path = Path(path)
    if path.is_dir():
        raise MultiHyRLError(f"{what} '{path}' is a folder, not a file")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise MultiHyRLError(f"{what} '{path}': cannot create its folder ({exc.strerror or exc})") from None
    if not os.access(path.parent, os.W_OK | os.X_OK) or (path.exists() and not os.access(path, os.W_OK)):
        raise MultiHyRLError(f"{what} '{path}' cannot be written (permission denied)")


def check_folder_writable(path: str | Path, what: str) -> None:
    """Before any work: the folder `path` exists as a writable folder, or can be made (its nearest
    existing ancestor is a writable folder); nothing is created. One `MultiHyRLError` naming `what` otherwise."""
    from .errors import MultiHyRLError

    path = Path(path)
    ancestor = path
    while not ancestor.exists() and ancestor != ancestor.parent:
        ancestor = ancestor.parent
    if not ancestor.is_dir():
        raise MultiHyRLError(f"{what} '{path}': '{ancestor}' is a file, not a folder")
    if not os.access(ancestor, os.W_OK | os.X_OK):
        raise MultiHyRLError(f"{what} '{path}' cannot be written (permission denied on '{ancestor}')")


# ----------------------------------------------------------------------------- run-folder locks
LOCK_NAME = ".lock"
"""The file that marks a run folder as being written (`folder_lock`)."""


def _boot_id() -> str:
    try:
        return Path("/proc/sys/kernel/random/boot_id").read_text().strip()
    except OSError:
        return ""


def _process_start(pid: int) -> str:
    """The start time of process `pid` in clock ticks since boot ("" when unknown or not running), so
    that a pid reused by another process is not taken for the lock's holder."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rpartition(")")[2].split()[19]
    except (OSError, IndexError):
        return ""


def _alive(holder: dict) -> bool:
    """Whether the process that wrote a lock still runs: same boot, the pid exists and started when
    the lock says (where /proc tells; elsewhere, whether the pid exists)."""
    import os

    pid = holder.get("pid")
    if not isinstance(pid, int) or holder.get("boot_id", "") != _boot_id():
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        pass
    started = _process_start(pid)
    return not started or not holder.get("process_start") or started == holder["process_start"]


def lock_holder(folder: str | Path) -> dict | None:
    """The live holder of `folder`'s lock (its pid, command, start), or None: no lock, or a stale one
    left by a process that was killed."""
    path = Path(folder) / LOCK_NAME
    try:
        holder = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return holder if isinstance(holder, dict) and _alive(holder) else None


def refuse_if_locked(folder: str | Path) -> None:
    """The error `folder_lock` would raise, now, before any work: a command checks its output folder first."""
    from .errors import MultiHyRLError

    if (holder := lock_holder(folder)) is not None and holder.get("pid") != os.getpid():
        raise MultiHyRLError(_busy_message(Path(folder).resolve(), holder))


def _busy_message(folder: Path, holder: dict) -> str:
    return (f"'{folder}' is being written by another run (pid {holder['pid']}, `{holder.get('command', '?')}`, "
            f"since {holder.get('started', '?')}); wait for it to finish or stop it (kill {holder['pid']}), then run "
            "again")


class folder_lock:
    """`with folder_lock(DIR, command):` marks DIR as written by this process (`DIR/.lock`). A second
    process asking for it while the holder runs gets one `MultiHyRLError` naming the holder; a lock
    left by a killed process is stale and taken over. Re-entrant within the process that holds it."""

    _held: dict[Path, int] = {}

    def __init__(self, folder: str | Path, command: str):
        self.folder, self.command = Path(folder).resolve(), command

    def __enter__(self) -> "folder_lock":
        import datetime
        import os

        from .errors import MultiHyRLError

        if self.folder in folder_lock._held:
            folder_lock._held[self.folder] += 1
            return self
        self.folder.mkdir(parents=True, exist_ok=True)
        path = self.folder / LOCK_NAME
        me = {"pid": os.getpid(), "process_start": _process_start(os.getpid()), "boot_id": _boot_id(),
              "command": self.command, "started": datetime.datetime.now().strftime("%Y-%m-%dT%H:%M:%S%z")}
        for _ in range(2):
            try:
                fd = os.open(path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
            except FileExistsError:
                holder = lock_holder(self.folder)
                if holder is not None:
                    raise MultiHyRLError(_busy_message(self.folder, holder)) from None
                path.unlink(missing_ok=True)  # stale: its process is gone
                continue
            with os.fdopen(fd, "w") as f:
                json.dump(me, f)
            folder_lock._held[self.folder] = 1
            return self
        raise MultiHyRLError(f"could not lock '{self.folder}' (another process keeps creating {path})")

    def __exit__(self, *exc) -> None:
        folder_lock._held[self.folder] -= 1
        if folder_lock._held[self.folder] == 0:
            del folder_lock._held[self.folder]
            (self.folder / LOCK_NAME).unlink(missing_ok=True)
