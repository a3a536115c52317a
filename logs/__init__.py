"""Recording: MCAP schemas, writer, reader and run summary (DESIGN §4.2)."""

from .recorder import Recorder

__all__ = ["Recorder"]
