"""The flight log: MCAP files of every flight, and what is read back from them.

=============================  ==============================================================
module                         job
=============================  ==============================================================
``schema``                     the channels, their jsonschemas and rates: what a log holds
``sink``                       the seam between producers and the writer (:class:`LogSink`,
                               :class:`LogClock`)
``recorder``                   the writer (:class:`FlightRecorder`) and its flush thread
``recorder_process``           the writer in a process of its own (the flight app's sink)
``encoding``                   messages as JSON bytes; validation against the schemas
``provenance``                 the ``twinlift`` metadata record: mission, versions, git
``reader``                     :func:`read_log`, also of truncated and damaged files
``replay``                     Table I of a log; a log re-run through a fresh controller
``plots``                      figures of a replayed flight
``figures``                    several flights on the same axes (paper-style, PNG + PDF)
``status``                     aborted, cut short, truncated, error window not covered
``tables``                     Table I and the metrics as rich tables within 80 columns
``scene``                      Foxglove's well-known messages, derived on the writer's side
``live``                       the Foxglove WebSocket server: live, or a log served again
``layout``                     the Foxglove layout shipped in ``docs/foxglove``
``replay_cli``                 ``groundstation replay``
=============================  ==============================================================

Nothing here imports the flight app (:mod:`groundstation.flight`): the log is below it.
"""

from groundstation.flightlog.errors import (
    LogReadError,
    MessageValidationError,
    NotMcapError,
    RecorderError,
    ReplayError,
    UnknownTopicError,
)
from groundstation.flightlog.reader import FlightLog, TopicLog, read_log
from groundstation.flightlog.recorder import FlightRecorder
from groundstation.flightlog.sink import LogClock, LogSink, NullSink

__all__ = [
    "FlightLog",
    "FlightRecorder",
    "LogClock",
    "LogReadError",
    "LogSink",
    "MessageValidationError",
    "NotMcapError",
    "NullSink",
    "RecorderError",
    "ReplayError",
    "TopicLog",
    "UnknownTopicError",
    "read_log",
]
