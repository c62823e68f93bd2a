"""User-facing errors. The CLI prints their message and exits non-zero, without a traceback."""


class MultiHyRLError(Exception):
    """Base class of every error caused by bad input (files, names, arguments)."""


class LayoutError(MultiHyRLError):
    """An obstacle layout is malformed or violates a property it does not declare relaxed."""


class CheckpointError(MultiHyRLError):
    """A checkpoint or agent file is missing, corrupt, or does not match the architecture."""


class TrainingInterrupted(MultiHyRLError):
    """Training stopped by a signal (SIGTERM, SIGHUP) after writing a checkpoint that `--resume` continues.

    `signum` is the signal; `exit_code` (128 + signum, the shell's convention: 143 for SIGTERM)
    is what the process should exit with."""

    def __init__(self, message: str, signum: int):
        super().__init__(message)
        self.signum = signum
        self.exit_code = 128 + int(signum)
