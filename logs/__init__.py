"""Recording: MCAP schemas, writer, reader and run summary (DESIGN §4.2)."""

from .reader import Recording, RecordingError, RecordingTruncatedWarning, Topic, read_recording
from .recorder import Recorder
from .summary import format_summary, summarize

__all__ = ["Recorder", "Recording", "RecordingError", "RecordingTruncatedWarning", "Topic",
           "format_summary", "read_recording", "summarize"]
