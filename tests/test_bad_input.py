"""The table of bad inputs (tests/bad_input_table.py): named error, exit status, nothing written, no traceback.

Run in-process (``funnel_jax.cli.main.main``) in a fresh working directory per row; nearly every row
fails in the preflight, before anything is compiled. A prepared dataset (one small sweep, made once)
is copied in for the rows that need one.
"""
import fcntl
import json
import os
import pathlib
import shutil

import pytest
from bad_input_table import DS, ROWS

from funnel_jax.cli.main import main


def run_cli(argv):
    try:
        return main(argv)
    except SystemExit as e:  # argparse
        return e.code


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    d = tmp_path_factory.mktemp("prepared")
    (d / "s.toml").write_text(DS)
    cwd = os.getcwd()
    os.chdir(d)
    try:
        assert run_cli(["sweep", "s.toml", "--out", "ds", "--no-progress"]) == 0
    finally:
        os.chdir(cwd)
    return d / "ds"


def damage(ds: pathlib.Path, how: str, stack: list) -> None:
    """Do ``how`` to the dataset ``ds`` (see the table's rows)."""
    c0, c1, man = ds / "chunk-000000.parquet", ds / "chunk-000001.parquet", ds / "_manifest.json"
    if how.startswith("legacy_"):  # as written before checksums: no chunk records
        doc = json.loads(man.read_text())
        doc.pop("chunks", None)
        man.write_text(json.dumps(doc))
        how = how[len("legacy_"):]
    if how == "truncate1":
        os.truncate(c1, 1000)
    elif how == "empty1":
        os.truncate(c1, 0)
    elif how == "copy0over1":
        shutil.copy(c0, c1)
    elif how == "flipbyte1":
        b = bytearray(c1.read_bytes())
        b[len(b) // 2] ^= 0xFF
        c1.write_bytes(bytes(b))
    elif how == "stray":
        shutil.copy(c0, ds / "chunk-000007.parquet")
    elif how == "garbage_manifest":
        man.write_text("{not json")
    elif how == "list_manifest":  # valid JSON of the wrong shape
        man.write_text("[1, 2]")
    elif how == "no_manifest":
        man.unlink()
    elif how == "only_dir":
        shutil.rmtree(ds)
        ds.mkdir()
    elif how == "remove1":
        c1.unlink()
    elif how == "claimed_live":  # another writer, alive (holding its claim's lock), computing chunk 1
        c1.unlink()
        (ds / "_claims").mkdir()
        claim = ds / "_claims" / "otherhost-1.json"
        claim.write_text(json.dumps({"pid": 1, "host": "otherhost", "chunks": [0, 1]}))
        f = open(claim)
        fcntl.flock(f, fcntl.LOCK_EX)
        stack.append(f)
    else:
        raise ValueError(how)


def snapshot(root: pathlib.Path) -> dict:
    return {str(p.relative_to(root)): (p.stat().st_size, p.stat().st_mtime_ns)
            for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.mark.parametrize("case", ROWS, ids=[c.id for c in ROWS])
def test_bad_input(case, tmp_path, monkeypatch, capsys, request):
    work, crash = tmp_path / "work", tmp_path / "crash"
    work.mkdir()
    monkeypatch.setenv("FUNNEL_JAX_CRASH_DIR", str(crash))
    for k, v in case.env.items():
        monkeypatch.setenv(k, v)
    for name, content in case.files.items():
        p = work / name
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_bytes(content if isinstance(content, bytes) else content.encode())
    held = []
    if case.dataset:
        shutil.copytree(request.getfixturevalue("dataset"), work / case.dataset)
        if case.damage:
            damage(work / case.dataset, case.damage, held)
    monkeypatch.chdir(work)
    before = snapshot(work)
    try:
        code = run_cli(case.argv)
    finally:
        for f in held:
            f.close()
    err = capsys.readouterr().err
    assert code == case.code, f"exit {code}, expected {case.code}: {err}"
    for w in case.words:
        assert w in err, f"{w!r} not in: {err}"
    assert "Traceback" not in err and "internal error" not in err, err
    assert snapshot(work) == before, "the command wrote or changed files"
    assert not crash.exists() or not list(crash.iterdir())


def test_the_table_covers_every_class_of_the_issue_with_several_cases():
    from collections import Counter

    per_class = Counter(c.cls for c in ROWS)
    assert len(ROWS) >= 80 and len({c.id for c in ROWS}) == len(ROWS)
    assert all(per_class[k] >= 3 for k in range(1, 9)), per_class
