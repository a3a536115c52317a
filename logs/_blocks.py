"""Compiled encoding of blocks of fixed-layout messages (`Recorder.write_rows`).

Imported on first use, so that reading recordings does not load numba.
"""

from __future__ import annotations

import numpy as np
from numba import njit

#: Bytes of an MCAP message record ahead of its payload: opcode, record length, channel id,
#: sequence, log time, publish time (``_mcap._MESSAGE_HEADER``).
RECORD_HEADER_BYTES = 31


@njit(cache=True)
def _put_uint(out, position, value, nbytes):
    for k in range(nbytes):
        out[position + k] = (value >> (8 * k)) & 0xFF


@njit(cache=True)
def message_records(rows, template, offsets, widths, channel_id, last_time, records, log_times):
    """The MCAP message records of one channel, one per row of ``rows`` (float64, C order),
    into ``records`` (rows, `RECORD_HEADER_BYTES` + payload bytes) and their log times into
    ``log_times``.

    Payload: ``template`` with, for each k, ``widths[k]`` doubles of the row (consecutive
    columns, little-endian) at byte ``offsets[k]``. Log time: ``rows[i, 0]`` s in integer ns
    (rounded half to even, as Python's ``round``), raised to the channel's last one
    (``McapWriter.add_message``'s rule). Returns the channel's last log time, or -1 if a time is
    not finite and >= 0 (nothing to be written then).
    """
    n, size = rows.shape[0], template.shape[0]
    for i in range(n):
        t = rows[i, 0]
        if not (t >= 0.0) or t == np.inf:
            return -1
    row_bytes = rows.reshape(-1).view(np.uint8)
    columns = rows.shape[1]
    for i in range(n):
        ns = np.int64(np.rint(rows[i, 0] * 1e9))
        if ns < last_time:
            ns = last_time
        last_time = ns
        log_times[i] = ns
        out = records[i]
        out[0] = 0x05
        _put_uint(out, 1, 22 + size, 8)
        _put_uint(out, 9, channel_id, 2)
        _put_uint(out, 11, 0, 4)
        _put_uint(out, 15, ns, 8)
        _put_uint(out, 23, ns, 8)
        body = out[RECORD_HEADER_BYTES:]
        body[:] = template
        column = 0
        for k in range(offsets.shape[0]):
            source = 8 * (i * columns + column)
            width = 8 * widths[k]
            body[offsets[k]:offsets[k] + width] = row_bytes[source:source + width]
            column += widths[k]
    return last_time
