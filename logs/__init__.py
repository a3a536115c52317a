"""Recording: MCAP schemas, writer, reader and run summary (DESIGN §4.2)."""

from .reader import Recording, RecordingError, RecordingTruncatedWarning, Topic, read_recording
from .recorder import Recorder

__all__ = ["Recorder", "Recording", "RecordingError", "RecordingTruncatedWarning", "Topic",
           "read_recording"]
