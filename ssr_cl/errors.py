"""The exception family of ssr-cl.

Every error a user can cause ends as one line on stderr and an exit status (``cli.main``):
``UsageError`` (a bad flag or argument) exits with 2, every other ``SsrError`` with 1. Library
code raises these with a message that names the problem (the key, the file, the device) and
never prints.
"""


class SsrError(Exception):
    """A runtime error with a one-line message for the user (exit status 1)."""

    exit_status = 1


class UsageError(SsrError):
    """A bad command-line flag or argument (exit status 2)."""

    exit_status = 2


class SceneError(SsrError):
    """A scene file or mesh that cannot be loaded; the message names the file and the key."""


class DeviceError(SsrError):
    """An OpenCL device that cannot be found, selected or used."""


class KernelBuildError(SsrError):
    """An OpenCL program that failed to build; the message names the log file kept."""
