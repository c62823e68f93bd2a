"""Test-wide settings: JAX's persistent compilation cache is a fresh folder for each test run,
shared by the xdist workers and the subprocesses tests start (inherited through the environment),
and removed at the end (a `JAX_COMPILATION_CACHE_DIR` already set is used as it is). Tests neither
touch the CLI's cache folder nor depend on what an earlier run left; within one run a program
compiled once (e.g. the PPO update that a resume test runs again in a subprocess, or the small
programs of a training's op-by-op set-up) is loaded, not compiled again. A cached program is the
same XLA executable, so results do not change."""

import atexit
import os
import shutil
import tempfile

if "JAX_COMPILATION_CACHE_DIR" not in os.environ:  # the first process of the run (workers inherit it)
    _cache = tempfile.mkdtemp(prefix="multihyrl-tests-jax-")
    os.environ["JAX_COMPILATION_CACHE_DIR"] = _cache  # the CLI defers to it (`cli.compilation_cache_dir`)
    atexit.register(shutil.rmtree, _cache, True)
# every program, as the CLI keeps them (`cli.CACHE_MIN_COMPILE_SECONDS`): a training's op-by-op set-up alone
# compiles ~140 small programs (~8 s), which each later training process then loads in milliseconds
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")

import jax  # noqa: E402

jax.config.update("jax_compilation_cache_dir", os.environ["JAX_COMPILATION_CACHE_DIR"])
jax.config.update("jax_persistent_cache_min_compile_time_secs",
                  float(os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"]))


def assert_figure(path, min_width: int = 400, min_height: int = 300) -> None:
    """The file is a PNG that decodes, at least this many pixels, and not one flat colour."""
    import matplotlib.image
    import numpy as np

    image = matplotlib.image.imread(str(path))
    assert image.ndim == 3 and image.shape[0] >= min_height and image.shape[1] >= min_width, image.shape
    assert float(np.std(image[..., :3])) > 0.01, "the figure is blank"


import pytest  # noqa: E402


@pytest.fixture(autouse=True, scope="module")
def _free_compiled_code():
    """Drop JAX's compiled executables after each test module: every executable keeps memory
    mappings, and one process running the whole suite would otherwise near the kernel's limit
    on them (vm.max_map_count, 65,530 here), where LLVM fails with 'Cannot allocate memory'."""
    yield
    import jax

    jax.clear_caches()


LONGEST_MODULES = ("test_reproduce.py", "test_attacks.py", "test_falsify.py", "test_policies.py", "test_ppo.py",
                   "test_cli_pipeline.py", "test_appendix_c.py", "test_supervisor.py", "test_gym_cli.py",
                   "test_multi_seed.py", "test_stop_resume.py", "test_sb3.py")
"""Modules scheduled first, longest first (`pytest --durations`, 2026-12-22, the sum of each module's items: about
520 with the seed study, 200, 145, 135, 110, 100, 65, 60, 55, 55, 50, 45 s): `--dist loadfile --no-loadscope-reorder`
(pyproject.toml) hands modules to the two workers in collection order, and a long one started last would run alone at
the end while the other worker idles. Without `--no-loadscope-reorder` (pytest-xdist >= 3.8) xdist sorts the modules
by their number of tests instead and this order has no effect."""


def pytest_collection_modifyitems(items):
    rank = {name: i for i, name in enumerate(LONGEST_MODULES)}
    items.sort(key=lambda item: rank.get(item.path.name, len(LONGEST_MODULES)))  # stable: the rest keeps its order
