"""An .npz writer that deflates its members with ISA-L: the archives ``numpy.load`` and
``zipfile`` read, as ``numpy.savez_compressed`` writes them, in a tenth of the time.

``savez_compressed`` deflates through zlib at its default level 6, 1.0 s of CPU for a FAUST
sample's 42 MB; ISA-L's level 1 (python-isal, Intel's Intelligent Storage Acceleration
Library) writes the same raw-deflate streams in about 0.1 s, 2 % larger
(benches/timing/precompute_stages.py). ``zipfile`` takes no compressor of our own, so the
archive's records are packed here as the zip specification lays them out (PKWARE APPNOTE
6.3.10, 4.3.7 local file header, 4.3.12 central directory header, 4.3.16 end of central
directory record): no zip64, no data descriptors, one fixed timestamp, so the same arrays
give the same bytes. An archive that would need zip64 (4 GiB) is left to numpy's writer;
without python-isal, zlib at level 1 deflates (3–4 times slower than ISA-L, still a third
faster than level 6).
"""

from __future__ import annotations

import io
import struct
import zlib

import numpy as np

try:
    from isal import isal_zlib as _deflate
except ImportError:  # a platform without its wheel: the same format, through zlib
    _deflate = zlib

#: The deflate level: ISA-L's levels are 0–3 (1: 15.38 MB for a FAUST sample's 21.9 MB of
#: descriptors, against 15.30 MB at zlib's 6 and 15.52 MB at zlib's 1).
LEVEL = 1

_LOCAL = struct.Struct("<4s2B4HL2L2H")
_CENTRAL = struct.Struct("<4s4B4HL2L5H2L")
_END = struct.Struct("<4s4H2LH")
_DOS_DATE = (0 << 9) | (1 << 5) | 1  # 1980-01-01, the earliest a zip can say
_DEFLATED, _VERSION = 8, 20  # method 8; 2.0 is the version that deflate needs
_UNIX = 3
_LIMIT = 0xFFFF_FFFF


def _npy(array) -> bytes:
    buf = io.BytesIO()
    np.lib.format.write_array(buf, np.asanyarray(array), allow_pickle=False)
    return buf.getvalue()


def savez_deflated(file, level: int = LEVEL, **arrays) -> None:
    """Write ``arrays`` (name → array; no object arrays) to the binary file ``file`` as an
    .npz archive of deflated ``NAME.npy`` members, which ``numpy.load`` reads (each
    member's CRC-32 checked by ``zipfile`` as it is read)."""
    members = [(f"{name}.npy".encode("ascii"), _npy(a)) for name, a in arrays.items()]
    start = file.tell()
    if start + sum(len(raw) + len(raw) // 100 + 4096 for _, raw in members) >= _LIMIT:
        np.savez_compressed(file, **arrays)  # zip64 is numpy's and zipfile's to write
        return
    central = []
    for name, raw in members:
        crc = _deflate.crc32(raw) & _LIMIT
        packer = _deflate.compressobj(level, zlib.DEFLATED, -15)
        data = packer.compress(raw) + packer.flush()
        offset = file.tell()
        file.write(
            _LOCAL.pack(
                b"PK\x03\x04",
                _VERSION,
                0,
                0,
                _DEFLATED,
                0,
                _DOS_DATE,
                crc,
                len(data),
                len(raw),
                len(name),
                0,
            )  # fmt: skip
        )
        file.write(name)
        file.write(data)
        central.append((name, crc, len(data), len(raw), offset))
    directory = file.tell()
    for name, crc, packed, size, offset in central:
        file.write(
            _CENTRAL.pack(
                b"PK\x01\x02",
                _VERSION,
                _UNIX,
                _VERSION,
                0,
                0,
                _DEFLATED,
                0,
                _DOS_DATE,
                crc,
                packed,
                size,
                len(name),
                0,
                0,
                0,
                0,
                0o644 << 16,
                offset,
            )  # fmt: skip
        )
        file.write(name)
    end = file.tell()
    file.write(
        _END.pack(b"PK\x05\x06", 0, 0, len(central), len(central), end - directory, directory, 0)
    )
