"""MAVLink FTP (FILE_TRANSFER_PROTOCOL) answered as a vehicle with an empty, read-only file system.

sitl keeps no files, so every request gets the answer an autopilot gives for
a file it does not have; a ground station then falls back to its other path.
MAVProxy, for one, first asks for its parameters as the file @PARAM/param.pck
and waits about ten seconds for a reply before it sends PARAM_REQUEST_LIST;
a NAK makes it fall back at once.

The payload (the MAVLink FTP spec, https://mavlink.io/en/services/ftp.html):
    seq uint16, session uint8, opcode uint8, size uint8, req_opcode uint8,
    burst_complete uint8, padding uint8, offset uint32, data[239], little-endian.
A reply carries the request's seq + 1, its session, req_opcode = the request's
opcode, and opcode ACK or NAK; a NAK's data is one error code (size 1).
"""
from __future__ import annotations

import struct

HEADER = struct.Struct("<HBBBBBBI")
PAYLOAD_SIZE = 251                # FILE_TRANSFER_PROTOCOL's payload field

# Opcodes of a request.
TERMINATE_SESSION, RESET_SESSIONS, LIST_DIRECTORY, OPEN_FILE_RO, READ_FILE = 1, 2, 3, 4, 5
CREATE_FILE, WRITE_FILE, REMOVE_FILE, CREATE_DIRECTORY, REMOVE_DIRECTORY = 6, 7, 8, 9, 10
OPEN_FILE_WO, TRUNCATE_FILE, RENAME, CALC_FILE_CRC32, BURST_READ_FILE = 11, 12, 13, 14, 15
ACK, NAK = 128, 129

# Error codes a NAK carries.
ERR_INVALID_SESSION, ERR_UNKNOWN_COMMAND, ERR_FILE_PROTECTED, ERR_FILE_NOT_FOUND = 4, 7, 9, 10

_ANSWER = {
    TERMINATE_SESSION: None, RESET_SESSIONS: None,     # nothing is open: done
    LIST_DIRECTORY: ERR_FILE_NOT_FOUND, OPEN_FILE_RO: ERR_FILE_NOT_FOUND, REMOVE_FILE: ERR_FILE_NOT_FOUND,
    REMOVE_DIRECTORY: ERR_FILE_NOT_FOUND, TRUNCATE_FILE: ERR_FILE_NOT_FOUND, RENAME: ERR_FILE_NOT_FOUND,
    CALC_FILE_CRC32: ERR_FILE_NOT_FOUND,
    CREATE_FILE: ERR_FILE_PROTECTED, CREATE_DIRECTORY: ERR_FILE_PROTECTED, OPEN_FILE_WO: ERR_FILE_PROTECTED,
    READ_FILE: ERR_INVALID_SESSION, WRITE_FILE: ERR_INVALID_SESSION, BURST_READ_FILE: ERR_INVALID_SESSION,
}


def reply(payload) -> bytes | None:
    """The reply payload (PAYLOAD_SIZE bytes) to a request payload, or None for one that is not a request
    (too short, or itself an ACK/NAK: a vehicle never answers those)."""
    data = bytes(payload)
    if len(data) < HEADER.size:
        return None
    seq, session, opcode, _size, _req, _burst, _pad, _offset = HEADER.unpack_from(data)
    if opcode in (ACK, NAK):
        return None
    error = _ANSWER.get(opcode, ERR_UNKNOWN_COMMAND)
    head = HEADER.pack((seq + 1) & 0xFFFF, session, ACK if error is None else NAK, 0 if error is None else 1,
                       opcode, 0, 0, 0)
    body = b"" if error is None else bytes([error])
    return (head + body).ljust(PAYLOAD_SIZE, b"\0")
