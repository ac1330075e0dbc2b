"""The TensorBoard event files of a training run, written with tensorboardX.

Each seed folder gets one ``events.out.tfevents.*`` file per training program; every episode
is one ``Event`` at step = episode whose summary holds every finite scalar of the episode as a
``simple_value`` (a 32-bit float), tagged ``charts/…`` and ``losses/…`` by
:mod:`fleetbid.learn.run_folder`. ``tensorboard --logdir RUN`` shows them.

The file is written by tensorboardX's synchronous ``EventsWriter`` (the TFRecord writer under
its ``SummaryWriter``), from tensorboardX's own ``Event``/``Summary`` protocol buffers.
``SummaryWriter.add_scalar`` itself queues every scalar to a background thread: measured at
3–8 ms per episode of 22 scalars against 0.3–0.4 ms here, and ``flush`` there does not write
what is still queued; here :meth:`ScalarWriter.flush` puts every episode so far on disk.

:func:`read_scalars` reads a folder back with TensorBoard's own ``EventAccumulator`` (the
viewer's reader; the ``tensorboard`` package, installed with the ``learn`` extra).
"""

from __future__ import annotations

import itertools
import math
import os
import time
from collections.abc import Mapping
from pathlib import Path

from tensorboardX.event_file_writer import EventsWriter
from tensorboardX.proto.event_pb2 import Event
from tensorboardX.proto.summary_pb2 import Summary

#: The event files' names end ``.{pid}.{n}.fleetbid``: two writers of one process in one folder
#: within a second (an interrupted run resumed at once) never share a file.
_opened = itertools.count()


class ScalarWriter:
    """Appends scalar summaries to a new event file in ``logdir``."""

    def __init__(self, logdir: str | Path) -> None:
        self.logdir = Path(logdir)
        self.logdir.mkdir(parents=True, exist_ok=True)
        suffix = f".{os.getpid()}.{next(_opened)}.fleetbid"
        self._writer = EventsWriter(str(self.logdir / "events"), suffix)  # + the header event
        self._writer.flush()

    def add_scalars(
        self, scalars: Mapping[str, float], step: int, wall_time: float | None = None
    ) -> None:
        """Write ``{tag: value}`` at ``step`` as one event (non-finite values are skipped)."""
        values = [
            Summary.Value(tag=tag, simple_value=float(v))
            for tag, v in scalars.items()
            if math.isfinite(float(v))
        ]
        when = time.time() if wall_time is None else wall_time
        self._writer.write_event(Event(wall_time=when, step=step, summary=Summary(value=values)))

    def flush(self) -> None:
        self._writer.flush()

    def close(self) -> None:
        self._writer.close()

    def __enter__(self) -> ScalarWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def read_scalars(logdir: str | Path) -> dict[str, list[tuple[int, float]]]:
    """Every scalar in the event files of ``logdir`` as TensorBoard reads them:
    ``{tag: [(step, value), …]}`` (all of them: no sampling)."""
    from tensorboard.backend.event_processing import event_accumulator as ea

    acc = ea.EventAccumulator(str(logdir), size_guidance={ea.SCALARS: 0})
    acc.Reload()
    return {tag: [(e.step, e.value) for e in acc.Scalars(tag)] for tag in acc.Tags()[ea.SCALARS]}
