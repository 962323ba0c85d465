"""Progress of a sweep as its chunks finish: a tqdm bar on a terminal (samples/s, failures so far, ETA), plain lines
on a stream that is not one (a log, a pipe), at most one every :data:`LINE_EVERY` seconds and always the last.

Counted where the results arrive: in-process one chunk after another, under Dask the chunks of every worker as
the client receives them.
"""

from __future__ import annotations

import time

LINE_EVERY = 2.0  # [s] between plain progress lines


class Progress:
    """``update(samples, failures)`` per finished chunk; ``close()`` at the end. ``stream=None``: silent."""

    def __init__(self, stream, name: str, *, total_chunks: int, done_chunks: int, todo_samples: int):
        self.stream, self.name = stream, name
        self.total, self.done = total_chunks, done_chunks
        self.todo, self.ran, self.fails = todo_samples, 0, 0
        self.t0 = self.last = time.perf_counter()
        self.bar = None
        if stream is not None and todo_samples and hasattr(stream, "isatty") and stream.isatty():
            from tqdm import tqdm  # deferred: only a terminal shows a bar

            self.bar = tqdm(
                total=todo_samples,
                unit="samples",
                unit_scale=todo_samples >= 100_000,
                desc=f"afsmc sweep {name}",
                file=stream,
            )
            self._postfix()

    def _postfix(self) -> None:
        self.bar.set_postfix_str(f"chunks {self.done}/{self.total}, failures {self.fails}", refresh=False)

    def update(self, samples: int, failures: int) -> None:
        self.done += 1
        self.ran += samples
        self.fails += failures
        if self.bar is not None:
            self._postfix()
            self.bar.update(samples)
            return
        now = time.perf_counter()
        if self.stream is None or (now - self.last < LINE_EVERY and self.ran < self.todo):
            return
        self.last = now
        rate = self.ran / max(now - self.t0, 1e-9)
        eta = (self.todo - self.ran) / max(rate, 1e-9)
        print(
            f"afsmc sweep {self.name}: chunk {self.done}/{self.total}, {rate:.3g} samples/s, "
            f"failures {self.fails}/{self.ran} this run, eta {eta:.0f} s",
            file=self.stream,
            flush=True,
        )

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
