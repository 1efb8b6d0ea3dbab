"""Progress bars for long steps (rich), on stderr.

Shown only on a terminal: quiet when stderr is not a TTY (a log file, a pipe, a batch worker)
or when ``VGGTFACE_QUIET=1``. ``VGGTFACE_PROGRESS=1`` forces them on (on whatever stream
:func:`progress` is given), for a log that should show them or a test. Where they are used:
frames (per photo, per decoded video frame), VGGT (per chunk of views of the dense heads),
Pixel3DMM (per image), the solve (per round), model downloads (bytes).
"""

from __future__ import annotations

import os
import sys
from typing import IO, Callable, Iterable, Iterator, TypeVar

T = TypeVar("T")

_TRUE = ("1", "true", "yes", "on")


def forced() -> bool:
    """Whether ``VGGTFACE_PROGRESS`` forces the bars on (and ``VGGTFACE_QUIET`` is not set)."""
    return os.environ.get("VGGTFACE_PROGRESS", "").strip().lower() in _TRUE and not _quiet()


def _quiet() -> bool:
    return os.environ.get("VGGTFACE_QUIET", "").strip().lower() in _TRUE


def enabled(stream: IO[str] | None = None) -> bool:
    """Whether bars are shown on ``stream`` (default stderr): a TTY, or forced; never when quiet."""
    if _quiet():
        return False
    if forced():
        return True
    target = stream if stream is not None else sys.stderr
    try:
        return bool(target.isatty())
    except (AttributeError, ValueError):  # a closed or odd stream
        return False


def progress(items: Iterable[T], description: str, total: int | None = None,
             weight: Callable[[T], int] | None = None, stream: IO[str] | None = None) -> Iterator[T]:
    """Iterate ``items`` showing a transient progress bar (``description``, done/total, time).

    ``total`` defaults to ``len(items)``; ``weight(item)`` is how many units each item
    completes (e.g. the images in a batch; default 1). Nothing is drawn, and nothing imported,
    when :func:`enabled` is false.
    """
    if not enabled(stream):
        yield from items
        return
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    if total is None and hasattr(items, "__len__"):
        total = len(items)  # type: ignore[arg-type]
    console = Console(file=stream if stream is not None else sys.stderr, force_terminal=True if forced() else None)
    columns = (TextColumn("  {task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn())
    with Progress(*columns, transient=True, console=console) as bar:
        task = bar.add_task(description, total=total)
        for item in items:
            yield item
            bar.advance(task, weight(item) if weight is not None else 1)
            bar.refresh()


def byte_progress(chunks: Iterable[bytes], description: str, total: int | None, done: int = 0,
                  stream: IO[str] | None = None) -> Iterator[bytes]:
    """Iterate byte ``chunks`` of a transfer showing size, speed and time left (``done`` bytes
    were there before, a resumed download); like :func:`progress`, nothing is drawn unless
    :func:`enabled`."""
    if not enabled(stream):
        yield from chunks
        return
    from rich.console import Console
    from rich.progress import BarColumn, DownloadColumn, Progress, TextColumn, TimeRemainingColumn, TransferSpeedColumn

    console = Console(file=stream if stream is not None else sys.stderr, force_terminal=True if forced() else None)
    columns = (TextColumn("  {task.description}"), BarColumn(), DownloadColumn(), TransferSpeedColumn(),
               TimeRemainingColumn())
    with Progress(*columns, transient=True, console=console) as bar:
        task = bar.add_task(description, total=total, completed=done)
        for chunk in chunks:
            yield chunk
            bar.advance(task, len(chunk))
