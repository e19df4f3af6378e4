"""One-line messages to stderr that do not break a progress bar (``tqdm.write``)."""

import sys

from tqdm import tqdm


def say(message: str) -> None:
    tqdm.write(f"ssr-cl: {message}", file=sys.stderr)


def warn(message: str) -> None:
    say(f"warning: {message}")
