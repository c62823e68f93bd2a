"""Checkpoints in a framework-neutral format (docs/CHECKPOINTS.md).

An *agent* is `NAME.npz` (the parameter dict, SB3 names and layouts) plus `NAME.json`: format
tag, architecture (name -> shape), network and PPO config, seed, steps, git commit, command,
and the SHA-256 of the parameters. Loading checks the hash and the architecture and says
what is wrong. A *run* checkpoint (for `--resume`) stores the whole `Runner` pytree the same way.
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import json
import os
import subprocess
import zipfile
from pathlib import Path

import jax
import numpy as np

from ..errors import CheckpointError
from .networks import NetworkConfig, param_shapes

AGENT_FORMAT = "multihyrl-agent/1"
RUN_FORMAT = "multihyrl-run/1"


def params_hash(arrays: dict) -> str:
    """SHA-256 over (name, dtype, shape, bytes) of every array, names sorted."""
    digest = hashlib.sha256()
    for name in sorted(arrays):
        a = np.ascontiguousarray(np.asarray(arrays[name]))
        digest.update(f"{name}|{a.dtype.str}|{a.shape}|".encode())
        digest.update(a.tobytes())
    return digest.hexdigest()


def git_commit() -> str | None:
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, timeout=5,
                             cwd=Path(__file__).resolve().parent)
        return out.stdout.strip() or None
    except (OSError, subprocess.SubprocessError):
        return None


def _atomic_write(path: Path, write) -> None:
    tmp = path.with_name(path.name + ".tmp")
    write(tmp)
    os.replace(tmp, path)


def _save_npz(path: Path, arrays: dict) -> None:
    def write(tmp):
        with open(tmp, "wb") as f:
            np.savez(f, **{k: np.asarray(v) for k, v in arrays.items()})
    _atomic_write(path, write)


def _load_npz(path: Path) -> dict:
    if not path.exists():
        raise CheckpointError(f"missing file '{path}'")
    try:
        with np.load(path, allow_pickle=False) as data:
            return {k: data[k] for k in data.files}
    except (zipfile.BadZipFile, ValueError, OSError, EOFError) as exc:
        raise CheckpointError(f"'{path}' is not a readable .npz file ({exc})") from None


def _paths(path: str | Path) -> tuple[Path, Path]:
    path = Path(path)
    if path.is_dir():
        path = path / "agent.npz"
    stem = path.with_suffix("") if path.suffix in (".npz", ".json") else path
    return stem.with_suffix(".npz"), stem.with_suffix(".json")


def save_agent(path: str | Path, params: dict, network: NetworkConfig = NetworkConfig(), **meta) -> Path:
    """Write `path` (.npz) and its sidecar (.json); returns the .npz path."""
    npz, sidecar = _paths(path)
    npz.parent.mkdir(parents=True, exist_ok=True)
    arrays = {k: np.asarray(v) for k, v in params.items()}
    _save_npz(npz, arrays)
    info = {"format": AGENT_FORMAT, "params_sha256": params_hash(arrays),
            "architecture": {k: list(v.shape) for k, v in sorted(arrays.items())},
            "network": _jsonable(network), "git_commit": git_commit(),
            "created": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"), **meta}
    _atomic_write(sidecar, lambda tmp: tmp.write_text(json.dumps(info, indent=2) + "\n"))
    return npz


def _jsonable(obj):
    import dataclasses

    return json.loads(json.dumps(dataclasses.asdict(obj) if dataclasses.is_dataclass(obj) else obj))


def read_sidecar(path: str | Path) -> dict:
    _, sidecar = _paths(path)
    if not sidecar.exists():
        raise CheckpointError(f"missing sidecar '{sidecar}' (every agent .npz needs its .json)")
    try:
        return json.loads(sidecar.read_text())
    except ValueError as exc:
        raise CheckpointError(f"sidecar '{sidecar}' is not valid JSON ({exc})") from None


def load_agent(path: str | Path) -> tuple[dict, dict]:
    """(params, sidecar) from an agent file, verified against its hash and architecture."""
    npz, _ = _paths(path)
    info = read_sidecar(path)
    if info.get("format") != AGENT_FORMAT:
        raise CheckpointError(f"'{npz}': unknown format {info.get('format')!r}, expected {AGENT_FORMAT!r}")
    arrays = _load_npz(npz)
    digest = params_hash(arrays)
    if digest != info.get("params_sha256"):
        raise CheckpointError(f"'{npz}': parameter hash {digest[:12]}... does not match the sidecar's "
                              f"{str(info.get('params_sha256'))[:12]}... (file corrupt or replaced)")
    network = NetworkConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in info.get("network", {}).items()})
    check_architecture(arrays, network, str(npz))
    return {k: jax.numpy.asarray(v) for k, v in arrays.items()}, info


def check_architecture(arrays: dict, network: NetworkConfig, where: str) -> None:
    expected = param_shapes(network)
    missing = sorted(set(expected) - set(arrays))
    extra = sorted(set(arrays) - set(expected))
    wrong = [f"{k}: {tuple(arrays[k].shape)} != {expected[k]}" for k in expected
             if k in arrays and tuple(arrays[k].shape) != tuple(expected[k])]
    if missing or extra or wrong:
        parts = ([f"missing {missing}"] if missing else []) + ([f"unexpected {extra}"] if extra else []) + wrong
        raise CheckpointError(f"'{where}' does not match the App. A.2 architecture: " + "; ".join(parts))


def save_run(directory: str | Path, runner, **meta) -> None:
    """Save a whole training `Runner` (params, optimizer, env states, RNG) for `--resume`."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    leaves = jax.tree_util.tree_leaves(runner)
    arrays = {f"leaf_{i:04d}": np.asarray(x) for i, x in enumerate(leaves)}
    _save_npz(directory / "run.npz", arrays)
    info = {"format": RUN_FORMAT, "sha256": params_hash(arrays), "n_leaves": len(leaves), **meta}
    _atomic_write(directory / "run.json", lambda tmp: tmp.write_text(json.dumps(info, indent=2) + "\n"))


def load_run(directory: str | Path, template):
    """Restore a `Runner` saved by `save_run`, checked leaf by leaf against `template`."""
    directory = Path(directory)
    try:
        info = json.loads((directory / "run.json").read_text())
    except (OSError, ValueError) as exc:
        raise CheckpointError(f"no readable run checkpoint in '{directory}' ({exc})") from None
    arrays = _load_npz(directory / "run.npz")
    if params_hash(arrays) != info.get("sha256"):
        raise CheckpointError(f"run checkpoint in '{directory}' is corrupt (hash mismatch)")
    leaves, treedef = jax.tree_util.tree_flatten(template)
    if len(arrays) != len(leaves):
        raise CheckpointError(f"run checkpoint in '{directory}' has {len(arrays)} arrays, this config needs "
                              f"{len(leaves)} (different configuration?)")
    restored = []
    for i, ref in enumerate(leaves):
        a = arrays[f"leaf_{i:04d}"]
        if a.shape != np.shape(ref) or a.dtype != np.asarray(ref).dtype:
            raise CheckpointError(f"run checkpoint in '{directory}': array {i} is {a.dtype}{a.shape}, "
                                  f"expected {np.asarray(ref).dtype}{np.shape(ref)} (different configuration?)")
        restored.append(jax.numpy.asarray(a))
    return jax.tree_util.tree_unflatten(treedef, restored), info
