"""Reading the package's files: every failure is one `CheckpointError` naming the file.

A truncated or byte-flipped `.npz` raises `zipfile.BadZipFile`, `zlib.error`, `EOFError` or
`ValueError` from NumPy; a sidecar can be missing or not JSON. Callers get one clear error for
all of them (the CLI prints it and exits 2), and then check the arrays' hash against the sidecar.
"""

from __future__ import annotations

import hashlib
import json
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
