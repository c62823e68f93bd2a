"""Test-wide settings: the CLI's persistent JAX compilation cache stays off, so tests neither
write to the user's cache folder nor depend on what it holds."""

import os

os.environ.setdefault("MULTIHYRL_COMPILATION_CACHE", "off")
