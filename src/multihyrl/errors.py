"""User-facing errors. The CLI prints their message and exits non-zero, without a traceback."""


class MultiHyRLError(Exception):
    """Base class of every error caused by bad input (files, names, arguments)."""


class LayoutError(MultiHyRLError):
    """An obstacle layout is malformed or violates a property it does not declare relaxed."""


class CheckpointError(MultiHyRLError):
    """A checkpoint or agent file is missing, corrupt, or does not match the architecture."""
