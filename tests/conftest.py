"""Test-wide settings: the CLI's persistent JAX compilation cache stays off, so tests neither
write to the user's cache folder nor depend on what it holds."""

import os

os.environ.setdefault("MULTIHYRL_COMPILATION_CACHE", "off")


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
