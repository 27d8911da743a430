"""Progress bars for the jobs: a job's `run(cfg, out, progress=None)` takes a `Progress` (the CLI passes `bars`)."""

from __future__ import annotations

import sys
from collections.abc import Callable
from typing import Protocol


class Bar(Protocol):
    def update(self, n: int, note: str = "") -> None:
        """Move to `n` done (absolute) and show `note`."""

    def close(self) -> None: ...


Progress = Callable[[str, int, str], Bar]  # progress(description, total, unit) -> a new bar


class _Tqdm:
    def __init__(self, desc: str, total: int, unit: str):
        from tqdm import tqdm

        self._bar = tqdm(total=total, desc=desc, unit=unit, unit_scale=unit == "env-step", file=sys.stderr,
                         dynamic_ncols=True)

    def update(self, n: int, note: str = "") -> None:
        self._bar.update(n - self._bar.n)
        if note:
            self._bar.set_postfix_str(note)

    def close(self) -> None:
        self._bar.close()


def bars(desc: str, total: int, unit: str = "epoch") -> Bar:
    """A tqdm bar on stderr: the one `Progress` implementation."""
    return _Tqdm(desc, total, unit)


def meta_note(record) -> str:
    """The test losses of a meta-training record (learners.meta_train), or '' where it holds none."""
    if record is None or "test/before" not in record:
        return ""
    import numpy as np

    return f"test MSE before {np.mean(record['test/before']):.3g} after {np.mean(record['test/after']):.3g}"


def meta_progress(progress: Progress | None, desc: str, total: int):
    """(bar, callback) for `learners.meta_train.train(progress=...)`'s (epoch, total, record); (None, None)
    without `progress`."""
    if progress is None:
        return None, None
    bar = progress(desc, total, "epoch")
    return bar, lambda e, n, r: bar.update(e, meta_note(r))
