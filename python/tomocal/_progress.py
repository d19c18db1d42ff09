"""The callback the Rust loops call: the user's own, and a progress bar when asked."""

from __future__ import annotations

import sys
from typing import Callable, Optional


class _TextBar:
    """A one-line bar on stderr, for when tqdm is not installed."""

    def __init__(self, total: int, desc: str):
        self.total, self.desc, self.n = total, desc, 0

    def update(self, n: int, note: str) -> None:
        self.n = n
        filled = int(20 * min(n, self.total) / max(self.total, 1))
        sys.stderr.write(f"\r{self.desc} [{'=' * filled:<20}] {n}/{self.total} {note}   ")
        sys.stderr.flush()

    def close(self) -> None:
        sys.stderr.write("\n")


class _TqdmBar:
    def __init__(self, total: int, desc: str):
        from tqdm.auto import tqdm

        self.bar = tqdm(total=total, desc=desc)

    def update(self, n: int, note: str) -> None:
        self.bar.update(n - self.bar.n)
        self.bar.set_postfix_str(note)

    def close(self) -> None:
        self.bar.close()


def bar(total: int, desc: str):
    try:
        return _TqdmBar(total, desc)
    except ImportError:
        return _TextBar(total, desc)


class Callback:
    """Combines the user's callback (which stops the run by returning False) with a bar."""

    def __init__(self, user: Optional[Callable], progress: bool, total: int, desc: str,
                 key: str):
        if user is not None and not callable(user):
            raise TypeError(f"callback = {user!r} is not callable")
        self.user, self.key = user, key
        self.bar = bar(total, desc) if progress else None

    def __call__(self, record: dict):
        if self.bar is not None:
            note = f"residual {record.get('relative_residual', float('nan')):.3e}"
            self.bar.update(record[self.key], note)
        if self.user is not None:
            return self.user(record)
        return None

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()

    @property
    def native(self):
        """What to hand to Rust: nothing when there is nothing to call (no GIL round trips)."""
        return self if (self.user is not None or self.bar is not None) else None
