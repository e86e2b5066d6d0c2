"""MAVLink FTP (FILE_TRANSFER_PROTOCOL) answered with a refusal, so clients fall back at once.

The simulator holds no files, so it does no FTP operation. Clients that try FTP first (MAVProxy fetches
parameters as ``@PARAM/param.pck``, then falls back to PARAM_REQUEST_LIST) would otherwise wait for
their timeout. Every request gets the NAK a MAVLink FTP server sends for an operation it does not
support (error UnknownCommand); TerminateSession and ResetSessions get an ACK, as there is nothing to end.
Payload layout: the MAVLink FTP header (seq uint16, session, opcode, size, req_opcode, burst_complete,
padding, offset uint32), then the data.
"""

from __future__ import annotations

import struct

OP_TERMINATE_SESSION, OP_RESET_SESSIONS, OP_ACK, OP_NAK = 1, 2, 128, 129
ERR_UNKNOWN_COMMAND = 7
PAYLOAD_BYTES = 251
_HEADER = struct.Struct("<HBBBBBBI")


def reply_payload(request: bytes) -> bytes | None:
    """The payload answering an FTP request, or None for what is itself a reply (ACK or NAK) or too short."""
    if len(request) < _HEADER.size:
        return None
    seq, session, opcode = _HEADER.unpack_from(request)[:3]
    if opcode in (OP_ACK, OP_NAK):
        return None
    if opcode in (OP_TERMINATE_SESSION, OP_RESET_SESSIONS):
        body = _HEADER.pack((seq + 1) & 0xFFFF, session, OP_ACK, 0, opcode, 0, 0, 0)
    else:
        body = _HEADER.pack((seq + 1) & 0xFFFF, session, OP_NAK, 1, opcode, 0, 0, 0) + bytes([ERR_UNKNOWN_COMMAND])
    return body.ljust(PAYLOAD_BYTES, b"\0")
