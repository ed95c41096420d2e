"""The flight recorder: one MCAP file per flight, viewable in Foxglove, replayable offline.

`writer` records (a background thread, never the control loop, encodes and writes) the topics
`schemas` describes, `reader` reads back what a file holds (also a file whose writer was
killed), `replay` re-runs the planner on the recorded frames, `plots` draws a flight's report.
"""

from companion.recorder.writer import FlightRecorder, RecorderStats

__all__ = ["FlightRecorder", "RecorderStats"]
