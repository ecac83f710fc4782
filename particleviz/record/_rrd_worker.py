"""Decode ``.rrd`` files in a child process and hand their chunks back: run as a script (``python -I
_rrd_worker.py OUT IN...``), it imports only ``rerun_bindings`` and ``pyarrow`` (0.1 s to start where
``import rerun`` takes 1.5 s), so an abort in rerun's decoder on damaged bytes kills this child only.

For each input file it appends to OUT, flushed as it goes, one record per chunk: ``u32 file index,
u32 entity-path length, u32 is_static, u64 IPC length, entity path, Arrow IPC stream``; then a record
with the entity-path length ``0xFFFFFFFF`` saying the file was read to its end (IPC length 0) or failed
(the IPC bytes are the error's text). A file without such a record killed the child.

Only the standard library, ``rerun_bindings`` and ``pyarrow`` may be imported here.
"""

from __future__ import annotations

import struct
import sys
import warnings

DONE = 0xFFFFFFFF
RECORD = struct.Struct("<IIIQ")


def main(argv: list[str]) -> int:
    import pyarrow as pa
    from rerun_bindings import RrdReaderInternal

    out_path, inputs = argv[0], argv[1:]
    with open(out_path, "ab") as out:
        for index, path in enumerate(inputs):
            error = b""
            try:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")  # "RRD file has no footer/manifest"
                    for chunk in RrdReaderInternal(path).stream():
                        rb = chunk.to_record_batch()
                        sink = pa.BufferOutputStream()
                        with pa.ipc.new_stream(sink, rb.schema) as w:
                            w.write_batch(rb)
                        ipc = sink.getvalue()
                        ep = chunk.entity_path.encode()
                        out.write(RECORD.pack(index, len(ep), int(chunk.is_static), ipc.size))
                        out.write(ep)
                        out.write(ipc)
                        out.flush()
            except BaseException as exc:  # rerun refuses the file (or panics): say so, go on with the next
                error = " ".join(f"{type(exc).__name__}: {exc}".split())[:300].encode()
            out.write(RECORD.pack(index, DONE, 0, len(error)))
            out.write(error)
            out.flush()
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
