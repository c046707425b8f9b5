"""The held-out predictions as a log beside the measurements (``flexid-evaluate predictions=mcap``).

One MCAP file per held-out sortie, ``<out_dir>/predictions/<sortie>.mcap``, in the sortie files'
own layout (protobuf double fields, one message per row and topic; Foxglove and the ``mcap`` CLI
read it as they are), on the sortie's own clock. For every channel group of the outputs (``/imu``,
``/air_data``):

- ``/measured/<group>``: the measured outputs;
- ``/predicted/one_step/<group>`` and ``/error/one_step/<group>``: the network's one-step
  prediction of each row and its error (predicted − measured, heading wrapped to ±180°);
- ``/predicted/free_run_segment/<group>`` and ``/error/free_run_segment/<group>``: the free-run
  over each whole continuous segment, started from its first window (no NaN-free row otherwise);

each message also carrying ``timestamp``, seconds on the sortie's clock, so a plot can use either
the log time or the payload's. The rows are those the evaluation scored (from the window's end
in each segment): the numbers in the file are those of ``metrics.csv``.
"""
from __future__ import annotations

import io

import numpy as np
import pandas as pd

from flexid.data.channels import ChannelSet
from flexid.data.sortie_file import write_topics
from flexid.evaluation.evaluate import Evaluation, HeldOutSortie
from flexid.evaluation.metrics import errors

MODES = ("one_step", "free_run_segment")


def predictions_mcap(evaluation: Evaluation, sortie: HeldOutSortie, channels: ChannelSet) -> bytes:
    """The predictions log of one held-out sortie, as the bytes of an MCAP file."""
    e = evaluation
    time_s, measured, one_step = e.series["one_step", sortie.id]
    columns: dict[str, np.ndarray] = {"timestamp": sortie.start_time_ns / 1e9 + time_s}
    layers = {"measured": measured, "predicted/one_step": one_step,
              "error/one_step": errors(measured, one_step, e.wrapping)}
    if ("free_run_segment", sortie.id) in e.series:
        free_time, free_measured, free_run = e.series["free_run_segment", sortie.id]
        # the same rows as one-step's (every row from a segment's first window on), placed by time
        at = np.searchsorted(free_time, time_s).clip(max=max(len(free_time) - 1, 0))
        found = (free_time[at] == time_s) if len(free_time) else np.zeros(len(time_s), dtype=bool)
        placed = np.full_like(one_step, np.nan)
        placed[found] = free_run[at[found]]
        layers["predicted/free_run_segment"] = placed
        layers["error/free_run_segment"] = errors(measured, placed, e.wrapping)
    by_topic, field_names = {}, {}
    for layer, values in layers.items():
        for k, name in enumerate(e.outputs):
            topic = f"/{layer}{channels.topic(name)}"
            column = f"{layer}:{name}"
            columns[column] = values[:, k]
            by_topic.setdefault(topic, ["timestamp"]).append(column)
            field_names[column] = name
    frame = pd.DataFrame(columns, index=pd.Index(time_s, name="time_s"))
    metadata = {"predictions": {"run": e.run, "checkpoint": str(e.checkpoint), "model": e.model,
                                "sortie": sortie.id, "sortie_file": str(sortie.path), "modes": list(layers),
                                "free_run_mode": e.free_run_mode}}
    stream = io.BytesIO()
    write_topics(stream, frame, by_topic, metadata, e.fs_hz, sortie.start_time_ns, field_names)
    return stream.getvalue()
