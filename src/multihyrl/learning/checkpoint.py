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

from ..config import config_from_dict
from ..errors import CheckpointError
from ..files import check_seal, read_json, read_npz, seal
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


def cpu_model() -> str:
    """The CPU's model name ('' where the OS does not say). XLA compiles for the host's instruction
    set, so float results, and so trained agents, are bit-identical only on the same kind of CPU
    (docs/NOTES.md, "Reproducibility across machines")."""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.partition(":")[2].strip()
    except OSError:
        pass
    import platform

    return platform.processor()


def git_commit() -> str | None:
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, timeout=5,
                             cwd=Path(__file__).resolve().parent)
        return out.stdout.strip() or None
    except (OSError, subprocess.SubprocessError):
        return None


def _atomic_write(path: Path, write) -> None:
    """`write(tmp)` then rename over `path`: a kill at any moment leaves the old file or the new one."""
    tmp = path.with_name(path.name + ".tmp")
    write(tmp)
    os.replace(tmp, path)


_ZIP_EPOCH = (1980, 1, 1, 0, 0, 0)


def _write_npz(f, arrays: dict) -> None:
    """What `np.savez` writes, minus its wall-clock timestamps: equal arrays give equal bytes."""
    with zipfile.ZipFile(f, "w", compression=zipfile.ZIP_STORED, allowZip64=True) as zf:
        for name, value in arrays.items():
            info = zipfile.ZipInfo(f"{name}.npy", date_time=_ZIP_EPOCH)
            info.compress_type = zipfile.ZIP_STORED
            info.create_system = 3
            info.external_attr = 0o644 << 16
            with zf.open(info, "w", force_zip64=True) as fid:
                np.lib.format.write_array(fid, np.asanyarray(value), allow_pickle=False)


def _save_npz(path: Path, arrays: dict) -> None:
    def write(tmp):
        with open(tmp, "wb") as f:
            _write_npz(f, {k: np.asarray(v) for k, v in arrays.items()})
    _atomic_write(path, write)


def _load_npz(path: Path) -> dict:
    return read_npz(path, "checkpoint")


def _paths(path: str | Path) -> tuple[Path, Path]:
    path = Path(path)
    if path.is_dir():
        path = path / "agent.npz"
    stem = path.with_suffix("") if path.suffix in (".npz", ".json") else path
    return stem.with_suffix(".npz"), stem.with_suffix(".json")


def save_model(path: str | Path, params: dict, fmt: str, **meta) -> Path:
    """Write a parameter dict to `path` (.npz) and its sealed sidecar (.json) under format tag
    `fmt`: the parameters' hash, their architecture (name -> shape), the git commit and `meta`."""
    npz, sidecar = _paths(path)
    npz.parent.mkdir(parents=True, exist_ok=True)
    arrays = {k: np.asarray(v) for k, v in params.items()}
    _save_npz(npz, arrays)
    info = {"format": fmt, "params_sha256": params_hash(arrays),
            "architecture": {k: list(v.shape) for k, v in sorted(arrays.items())}, "git_commit": git_commit(),
            "cpu_model": cpu_model(), "created": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"), **meta}
    info = seal(json.loads(json.dumps(info)))
    _atomic_write(sidecar, lambda tmp: tmp.write_text(json.dumps(info, indent=2) + "\n"))
    return npz


def load_model(path: str | Path, fmt: str) -> tuple[dict, dict]:
    """(arrays, sidecar) of a file written by `save_model` with tag `fmt`, checked against the
    sidecar's format, seal, hash and declared architecture."""
    npz, _ = _paths(path)
    info = read_sidecar(path)
    if info.get("format") != fmt:
        raise CheckpointError(f"'{npz}': unknown format {info.get('format')!r}, expected {fmt!r}")
    check_seal(info, _paths(path)[1])
    arrays = _load_npz(npz)
    digest = params_hash(arrays)
    if digest != info.get("params_sha256"):
        raise CheckpointError(f"'{npz}': parameter hash {digest[:12]}... does not match the sidecar's "
                              f"{str(info.get('params_sha256'))[:12]}... (file corrupt or replaced)")
    declared = {k: tuple(v) for k, v in info.get("architecture", {}).items()}
    actual = {k: tuple(v.shape) for k, v in arrays.items()}
    if declared != actual:
        wrong = sorted(k for k in set(declared) | set(actual) if declared.get(k) != actual.get(k))
        raise CheckpointError(f"'{npz}': the sidecar's architecture does not match the arrays ({', '.join(wrong)})")
    return arrays, info


def save_agent(path: str | Path, params: dict, network: NetworkConfig = NetworkConfig(), **meta) -> Path:
    """Write an agent: `path` (.npz) and its sidecar (.json), with its network config; returns the .npz path."""
    return save_model(path, params, AGENT_FORMAT, network=_jsonable(network), **meta)


def _jsonable(obj):
    import dataclasses

    return json.loads(json.dumps(dataclasses.asdict(obj) if dataclasses.is_dataclass(obj) else obj))


def read_sidecar(path: str | Path) -> dict:
    _, sidecar = _paths(path)
    if not sidecar.exists():
        raise CheckpointError(f"missing sidecar '{sidecar}' (every agent .npz needs its .json)")
    return read_json(sidecar, "agent sidecar")


def load_agent(path: str | Path) -> tuple[dict, dict]:
    """(params, sidecar) from an agent file, verified against its hash and architecture."""
    npz, _ = _paths(path)
    arrays, info = load_model(path, AGENT_FORMAT)
    try:
        network = config_from_dict(NetworkConfig, info.get("network", {}))
    except TypeError as exc:
        raise CheckpointError(f"'{npz}': the sidecar's network config is invalid ({exc})") from None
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
    """Save a whole training `Runner` (params, optimizer, env states, RNG) for `--resume`.

    The pair is replaced as one: both new files are written in full first (`run.npz.tmp`,
    `run.json.next`), then `run.npz` and `run.json` are renamed into place. A kill between the
    two renames leaves the new arrays beside `run.json.next`, which `load_run` then adopts.
    """
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    leaves = jax.tree_util.tree_leaves(runner)
    arrays = {f"leaf_{i:04d}": np.asarray(x) for i, x in enumerate(leaves)}
    info = {"format": RUN_FORMAT, "sha256": params_hash(arrays), "n_leaves": len(leaves), **meta}
    npz, sidecar, pending = directory / "run.npz", directory / "run.json", directory / "run.json.next"
    npz_tmp = npz.with_name(npz.name + ".tmp")
    with open(npz_tmp, "wb") as f:
        _write_npz(f, arrays)
    _atomic_write(pending, lambda tmp: tmp.write_text(json.dumps(info, indent=2) + "\n"))
    os.replace(npz_tmp, npz)
    os.replace(pending, sidecar)


def has_run(directory: str | Path) -> bool:
    """Whether `directory` holds a run checkpoint (possibly one whose last save `load_run` must finish)."""
    directory = Path(directory)
    return (directory / "run.json").exists() or ((directory / "run.json.next").exists()
                                                 and (directory / "run.npz").exists())


def _read_run_info(path: Path) -> dict | None:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def load_run(directory: str | Path, template):
    """Restore a `Runner` saved by `save_run`, checked leaf by leaf against `template` (arrays or
    `jax.ShapeDtypeStruct`s, e.g. from `jax.eval_shape`)."""
    directory = Path(directory)
    info = _read_run_info(directory / "run.json")
    pending = _read_run_info(directory / "run.json.next")
    if info is None and pending is None:
        raise CheckpointError(f"no readable run checkpoint in '{directory}' (run.json missing or not JSON)")
    arrays = _load_npz(directory / "run.npz")
    digest = params_hash(arrays)
    if info is None or digest != info.get("sha256"):
        if pending is None or digest != pending.get("sha256"):
            raise CheckpointError(f"run checkpoint in '{directory}' is corrupt (hash mismatch)")
        # killed between save_run's two renames: the new arrays are in place, finish the save
        info = pending
        os.replace(directory / "run.json.next", directory / "run.json")
    leaves, treedef = jax.tree_util.tree_flatten(template)
    if len(arrays) != len(leaves):
        raise CheckpointError(f"run checkpoint in '{directory}' has {len(arrays)} arrays, this config needs "
                              f"{len(leaves)} (different configuration?)")
    restored = []
    for i, ref in enumerate(leaves):
        a = arrays[f"leaf_{i:04d}"]
        shape, dtype = (tuple(ref.shape), np.dtype(ref.dtype)) if hasattr(ref, "dtype") else \
            (np.shape(ref), np.asarray(ref).dtype)
        if a.shape != shape or a.dtype != dtype:
            raise CheckpointError(f"run checkpoint in '{directory}': array {i} is {a.dtype}{a.shape}, "
                                  f"expected {dtype}{shape} (different configuration?)")
        restored.append(jax.numpy.asarray(a))
    return jax.tree_util.tree_unflatten(treedef, restored), info
