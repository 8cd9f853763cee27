"""A sweep's output directory: atomic, checksummed chunk files that make a sweep resumable.

Layout of ``DIR``::

    sweep.json                  what is being computed (config, sweep table, plan); resume checks it
    chunks/chunk-000012.parquet one finished chunk (rows = runs), written atomically
    chunks/chunk-000012.sha256  its SHA-256, written after it: a chunk counts only with a match
    chunks/writes-HOST-PID.log  one line per chunk that process HOST:PID wrote (an audit trail:
                                which process wrote what, and whether a chunk was written twice)
    results.parquet, summary.json, *.png   the merged results (summary.json is written last)

Every file is written to a hidden temporary file in the same directory, flushed, fsync'ed and
moved into place with ``os.replace`` (atomic on POSIX), then the directory is fsync'ed. A kill
at any point (SIGKILL included) leaves either the previous file or the new one, never half of
one; a leftover ``.NAME.PID.tmp`` never looks complete. On resume a chunk whose checksum is
missing or wrong, or whose rows are not the planned run ids, is recomputed.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import os
import socket
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

from ..errors import ConfigError


class OutputError(RuntimeError):
    """The output directory cannot be written (unwritable, full, ...): one line, the path and why."""


def _describe(err: OSError) -> str:
    return err.strerror or type(err).__name__


def _fsync_dir(path: Path):
    with contextlib.suppress(OSError):  # not every filesystem lets a directory be fsync'ed
        fd = os.open(path, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def atomic_write(path, data: bytes):
    """Write ``data`` to ``path`` atomically (temp file in the same directory + fsync + os.replace).

    Raises:
      OutputError: on any OSError; the temporary file is removed and ``path`` is untouched.
    """
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        with open(tmp, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
        _fsync_dir(path.parent)
    except OSError as err:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise OutputError(f"cannot write {path}: {_describe(err)}") from None
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise


def table_bytes(table: pa.Table) -> bytes:
    sink = io.BytesIO()
    pq.write_table(table, sink, compression="zstd")
    return sink.getvalue()


def sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def _canonical(obj) -> str:
    return json.dumps(obj, sort_keys=True, default=str)


class SweepStore:
    """The directory of one sweep. ``open`` checks it; chunks are then read and written by index."""

    def __init__(self, out, identity: dict, resume: bool):
        self.out = Path(out)
        self.chunks = self.out / "chunks"
        self.identity = identity
        self.resume = resume

    def open(self):
        """Create (or, with ``resume``, reopen) the directory; fail early if it cannot be written."""
        try:
            self.chunks.mkdir(parents=True, exist_ok=True)
        except OSError as err:
            raise OutputError(f"cannot create {self.chunks}: {_describe(err)}") from None
        marker = self.out / "sweep.json"
        if marker.exists():
            try:
                stored = json.loads(marker.read_text())
            except (OSError, ValueError):
                stored = None
            if not self.resume:
                raise ConfigError(f"--out {self.out} already holds a sweep: allowed --resume to finish it, "
                                  f"or a new directory")
            if stored is None or _canonical(stored) != _canonical(self.identity):
                differs = sorted(k for k in self.identity if stored is None or
                                 _canonical(stored.get(k)) != _canonical(self.identity[k]))
                raise ConfigError(f"--resume {self.out}: the directory holds a different sweep (differs in "
                                  f"{', '.join(differs) or 'sweep.json'}): allowed the same file, --runs and "
                                  f"--chunk as the interrupted run")
        else:
            # Probe: a read-only or full directory fails here, before anything compiles.
            atomic_write(marker, json.dumps(self.identity, indent=2, sort_keys=True, default=str).encode())
        return self

    def _paths(self, index: int):
        return self.chunks / f"chunk-{index:06d}.parquet", self.chunks / f"chunk-{index:06d}.sha256"

    def load_chunk(self, index: int, run_ids) -> tuple[pa.Table | None, str]:
        """A finished chunk's table, or (None, why it must be recomputed)."""
        data_path, sum_path = self._paths(index)
        if not data_path.exists():
            return None, "missing"
        try:
            data = data_path.read_bytes()
            expected = sum_path.read_text().strip()
        except OSError:
            return None, "no checksum"
        if sha256(data) != expected:
            return None, "checksum mismatch (truncated or corrupted)"
        try:
            table = pq.read_table(io.BytesIO(data))
        except (pa.ArrowException, OSError, ValueError):
            return None, "unreadable"
        if table.column("run_id").to_pylist() != [int(i) for i in run_ids]:
            return None, "holds other runs"
        return table, "ok"

    def write_chunk(self, index: int, table: pa.Table):
        """Data first, checksum second: a chunk without a matching checksum does not count."""
        data_path, sum_path = self._paths(index)
        data = table_bytes(table)
        atomic_write(data_path, data)
        atomic_write(sum_path, (sha256(data) + "\n").encode())
        self._log_write(index)

    def _log_write(self, index: int):
        # One file per process, so processes on several hosts never append to the same file.
        # Best effort: the log is for people and tests, a chunk counts by its checksum alone.
        with contextlib.suppress(OSError):
            with open(self.chunks / f"writes-{socket.gethostname()}-{os.getpid()}.log", "a") as fh:
                fh.write(f"{index}\n")

    def writes(self) -> dict[int, list[str]]:
        """Chunk index -> the processes (``HOST-PID``) that wrote it, in each one's order; a
        chunk written twice (recomputed after a kill) is listed twice."""
        out: dict[int, list[str]] = {}
        for log in sorted(self.chunks.glob("writes-*.log")):
            who = log.stem.removeprefix("writes-")
            for line in log.read_text().split():
                out.setdefault(int(line), []).append(who)
        return out

    def write(self, name: str, data: bytes):
        atomic_write(self.out / name, data)

    def merge(self, indices, name: str) -> str:
        """Stream the chunks, in order, into one Parquet file ``name`` (atomically); its SHA-256.

        One chunk in memory at a time, so merging 100,000 runs costs what one chunk does.
        """
        path = self.out / name
        tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
        writer = None
        try:
            for index in indices:
                data_path, sum_path = self._paths(index)
                data = data_path.read_bytes()
                if sha256(data) != sum_path.read_text().strip():
                    raise OutputError(f"{data_path} changed while merging (checksum mismatch): rerun with --resume")
                table = pq.read_table(io.BytesIO(data))
                if writer is None:
                    writer = pq.ParquetWriter(tmp, table.schema, compression="zstd")
                writer.write_table(table)
            if writer is not None:
                writer.close()
                writer = None
            with open(tmp, "rb+") as fh:
                os.fsync(fh.fileno())
            os.replace(tmp, path)
            _fsync_dir(self.out)
        except OSError as err:
            raise OutputError(f"cannot write {path}: {_describe(err)}") from None
        finally:
            if writer is not None:
                with contextlib.suppress(Exception):
                    writer.close()
            with contextlib.suppress(OSError):
                tmp.unlink()
        digest = hashlib.sha256()
        with open(path, "rb") as fh:
            for block in iter(lambda: fh.read(1 << 20), b""):
                digest.update(block)
        return digest.hexdigest()

    def schema(self, name: str) -> pa.Schema:
        return pq.read_schema(self.out / name)

    def read(self, name: str, columns=None) -> pa.Table:
        return pq.read_table(self.out / name, columns=columns, use_threads=False, pre_buffer=False)


__all__ = ["OutputError", "SweepStore", "atomic_write", "sha256", "table_bytes"]
