"""Integrity of a sweep dataset directory: chunk checksums, verified loading, writer claims.

- **Checksums.** When a chunk file is written its size and sha256 go into ``_manifest.json``
  (``"chunks": {"3": {"size": …, "sha256": …}}``). :func:`chunk_problem` tells a good chunk from a
  truncated, emptied, replaced or foreign one; ``--resume`` recomputes a bad chunk (saying so) and
  :func:`load_verified` refuses a damaged dataset with a :class:`DatasetError` naming the file.
  A chunk without a record (datasets written before checksums, or a writer killed between the
  chunk's rename and its record) is checked by content: it must read as parquet and hold exactly
  the runs of its index (``_chunk`` and ``_run_id``).
- **Claims.** A writer claims the chunks it is about to compute in ``_claims/HOST-PID.json`` and
  holds an exclusive ``flock`` on that file while it runs; the lock goes with the process however
  it ends (even SIGKILL), so a claim whose lock can be taken is stale and is removed. Claims are
  made under a short lock on ``_claims/.mutex``; a writer whose chunks overlap a live claim is
  refused before it computes anything. Disjoint shards (``--shard I/N``) run side by side.
"""
from __future__ import annotations

import contextlib
import fcntl
import hashlib
import json
import os
import pathlib
import socket
from collections.abc import Iterator

import pandas as pd

MANIFEST = "_manifest.json"
CLAIMS = "_claims"


class DatasetError(ValueError):
    """A sweep dataset directory that is damaged or not a dataset; the message names the file."""


class ChunksClaimed(ValueError):
    """Another live writer is computing some of the chunks this one would compute."""


def chunk_file(out: pathlib.Path, j: int) -> pathlib.Path:
    """The file of chunk ``j`` in the dataset directory ``out`` (chunk-000003.parquet: sorted as the chunks)."""
    return out / f"chunk-{j:06d}.parquet"


def file_record(path: pathlib.Path) -> dict:
    """{"size": bytes, "sha256": hex digest} of a file."""
    h = hashlib.sha256()
    size = 0
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
            size += len(block)
    return {"size": size, "sha256": h.hexdigest()}


def read_manifest(out: pathlib.Path) -> dict | None:
    """The manifest of ``out``, None if there is none; DatasetError if it is unreadable."""
    man = out / MANIFEST
    if not man.exists():
        return None
    try:
        doc = json.loads(man.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise DatasetError(f"{man}: unreadable ({e})") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("chunks", {}), dict):
        raise DatasetError(f"{man}: not a funnel-jax manifest")
    return doc


@contextlib.contextmanager
def _mutex(out: pathlib.Path) -> Iterator[None]:
    """An exclusive flock on the directory ``out`` itself (short: manifest updates and claims)."""
    fd = os.open(out, os.O_RDONLY)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)  # releases the lock


def write_manifest(out: pathlib.Path, manifest: dict) -> None:
    """Write ``manifest``, keeping the chunk records already there when it is the same sweep."""
    from funnel_jax.sim.io import write_text_atomic

    with _mutex(out):
        old = read_manifest(out) or {}
        keep = old.get("chunks", {}) if old.get("spec_sha256") == manifest.get("spec_sha256") else {}
        write_text_atomic(json.dumps({**manifest, "chunks": keep}, indent=2) + "\n", out / MANIFEST)


def record_chunk(out: pathlib.Path, j: int) -> None:
    """Add chunk j's size and sha256 to the manifest (after its file is in place)."""
    from funnel_jax.sim.io import write_text_atomic

    rec = file_record(chunk_file(out, j))
    with _mutex(out):
        doc = read_manifest(out) or {}
        chunks = dict(doc.get("chunks", {}))
        chunks[str(j)] = rec
        doc["chunks"] = dict(sorted(chunks.items(), key=lambda kv: int(kv[0])))
        write_text_atomic(json.dumps(doc, indent=2) + "\n", out / MANIFEST)


def _content_problem(path: pathlib.Path, j: int, n_runs: int, chunk_size: int) -> str | None:
    """Why a chunk file without a checksum record is not chunk j of this sweep (None: it is)."""
    import pyarrow.parquet as pq

    try:
        df = pq.read_table(path, columns=["_run_id", "_chunk"]).to_pandas()
    except Exception as e:  # pyarrow raises several types for a damaged file
        return f"not a readable parquet file ({type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''})"
    want = list(range(j * chunk_size, min((j + 1) * chunk_size, n_runs)))
    if df["_run_id"].tolist() != want or not (df["_chunk"] == j).all():
        return f"holds other runs than chunk {j} of this sweep (runs {want[0]}…{want[-1]} expected)"
    return None


def chunk_problem(out: pathlib.Path, j: int, manifest: dict) -> str | None:
    """None if chunk j of ``out`` is intact, else why not (missing files are not a problem here)."""
    path = chunk_file(out, j)
    rec = manifest.get("chunks", {}).get(str(j))
    if rec is None:
        return _content_problem(path, j, int(manifest["n_runs"]), int(manifest["chunk_size"]))
    size = path.stat().st_size
    if size != rec.get("size"):
        return f"{size} bytes, the manifest recorded {rec.get('size')} (truncated or replaced)"
    if file_record(path)["sha256"] != rec.get("sha256"):
        return "its sha256 differs from the manifest's (corrupted, or a file of another chunk or sweep)"
    return None


def verify(out: pathlib.Path, chunks: list[int], manifest: dict | None) -> tuple[list[int], dict[int, str]]:
    """(intact chunks among ``chunks`` whose files exist, {damaged chunk: why})."""
    good, bad = [], {}
    for j in chunks:
        if not chunk_file(out, j).exists():
            continue
        why = chunk_problem(out, j, manifest) if manifest else "no manifest"
        if why is None:
            good.append(j)
        else:
            bad[j] = why
    return good, bad


def load_verified(out: str | pathlib.Path) -> pd.DataFrame:
    """All finished rows of a sweep directory, sorted by ``_run_id``, every chunk verified.

    Raises:
      FileNotFoundError: no chunk files.
      DatasetError: a chunk that is truncated, corrupted, foreign or outside the sweep, or an
        unreadable manifest (naming the file and what to do).
    """
    out = pathlib.Path(out)
    if out.exists() and not out.is_dir():
        raise DatasetError(f"{out}: is a file, not a sweep dataset directory")
    files = sorted(out.glob("chunk-*.parquet"))
    if not files:
        raise FileNotFoundError(f"no chunk files in {out}")
    manifest = read_manifest(out)
    if manifest is None:
        raise DatasetError(f"{out}: chunk files but no {MANIFEST}; not a complete funnel-jax sweep directory")
    n = int(manifest.get("n_chunks", 0))
    expected = {chunk_file(out, j).name for j in range(n)}
    stray = [f.name for f in files if f.name not in expected]
    if stray:
        raise DatasetError(f"{out}: {stray[0]} is not a chunk of this sweep (it has {n} chunks)")
    frames = []
    for f in files:
        j = int(f.stem.split("-")[1])
        why = chunk_problem(out, j, manifest)
        if why is not None:
            raise DatasetError(f"{f}: damaged: {why}; rerun the sweep with --resume to recompute it")
        frames.append(pd.read_parquet(f))
    return pd.concat(frames, ignore_index=True).sort_values("_run_id", ignore_index=True)


# ---- writer claims -----------------------------------------------------------------------------


def _live_claims(out: pathlib.Path, mine: pathlib.Path) -> dict[str, set[int]]:
    """{claim file name: chunks} of the other live writers; stale claims are removed."""
    live = {}
    for p in sorted((out / CLAIMS).glob("*.json")):
        if p == mine:
            continue
        try:
            f = open(p)
        except FileNotFoundError:
            continue
        with f:
            try:
                fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:  # its writer is alive
                try:
                    live[p.stem] = set(json.loads(p.read_text()).get("chunks", []))
                except (OSError, json.JSONDecodeError):
                    live[p.stem] = set()  # being written: treat as claiming nothing yet known
                continue
            p.unlink(missing_ok=True)  # its writer is gone (the lock went with it)
    return live


@contextlib.contextmanager
def claim(out: pathlib.Path, decide) -> Iterator[list[int]]:
    """Claim the chunks ``decide()`` returns (called under the claims lock), for the ``with`` body.

    Raises:
      ChunksClaimed: some of them are claimed by another live writer (nothing is claimed then).
    """
    d = out / CLAIMS
    path = d / f"{socket.gethostname()}-{os.getpid()}.json"
    f = None
    try:
        with _mutex(out):
            d.mkdir(exist_ok=True)
            f = open(path, "w")
            fcntl.flock(f, fcntl.LOCK_EX)
            others = _live_claims(out, path)
            todo = decide()
            for who, chunks in others.items():
                clash = sorted(chunks & set(todo))
                if clash:
                    raise ChunksClaimed(
                        f"{out}: chunk(s) {', '.join(map(str, clash[:5]))}{'…' if len(clash) > 5 else ''} are being "
                        f"computed by another funnel-jax process ({who}); wait for it to finish and rerun with "
                        "--resume, or give this one other chunks with --shard")
            f.write(json.dumps({"pid": os.getpid(), "host": socket.gethostname(), "chunks": sorted(todo)}))
            f.flush()
        yield todo
    finally:
        with _mutex(out):
            path.unlink(missing_ok=True)
            if f is not None:
                f.close()
            with contextlib.suppress(OSError):
                d.rmdir()  # only when no other writer's claim is left
