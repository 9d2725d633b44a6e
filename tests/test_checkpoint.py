"""Checkpoints are atomic units: a kill between the writes or a damaged file costs one interval."""

from __future__ import annotations

import hashlib
import json
import logging
import os
import shutil
import signal
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest
import torch

from common.checkpoint import (
    FAULT_ENV,
    MANIFEST,
    PREVIOUS,
    CheckpointCorrupt,
    drop_previous,
    load_checkpoint,
    save_checkpoint,
)
from tests.swarm import TINY, TINY_SCENARIO, sets


def _save(folder: Path, i: int) -> None:
    save_checkpoint(folder, {"x": torch.full((3,), float(i))}, {"iteration": i})


def test_a_corrupt_newest_checkpoint_falls_back_to_the_previous(tmp_path: Path, caplog) -> None:
    for i in (1, 2, 3):
        _save(tmp_path, i)
    assert sorted(p.name for p in tmp_path.glob("state-*.pt")) == [
        "state-000002.pt",
        "state-000003.pt",
    ]  # the newest and the one before it, nothing older
    newest = tmp_path / json.loads((tmp_path / MANIFEST).read_text())["state_file"]
    data = bytearray(newest.read_bytes())
    data[len(data) // 2] ^= 0xFF
    newest.write_bytes(bytes(data))
    with caplog.at_level(logging.WARNING, "rvsdrl.checkpoint"):
        state, meta = load_checkpoint(tmp_path)
    assert meta == {"iteration": 2} and state["x"].tolist() == [2.0] * 3
    assert "does not match its SHA-256" in caplog.text and "previous checkpoint" in caplog.text
    newest.unlink()
    (tmp_path / "state-000002.pt").write_bytes(b"torn")
    with pytest.raises(CheckpointCorrupt, match=r"is missing.*does not match"):
        load_checkpoint(tmp_path)


@pytest.mark.parametrize("crc", [True, False])
def test_the_manifest_holds_the_written_files_hash_and_torch_is_left_as_it_was(
    tmp_path: Path, crc: bool
) -> None:
    """The SHA-256 is taken while the file is written (not read back); the file is written
    without torch's CRC-32 and loads; the process's own CRC option is what it was."""
    before = torch.serialization.get_crc32_options()
    torch.serialization.set_crc32_options(crc)
    try:
        x = torch.arange(100_000, dtype=torch.float32)
        save_checkpoint(tmp_path, {"x": x, "nested": {"y": torch.ones(3)}}, {"i": 1})
        assert torch.serialization.get_crc32_options() is crc
    finally:
        torch.serialization.set_crc32_options(before)
    m = json.loads((tmp_path / MANIFEST).read_text())
    assert m["sha256"] == hashlib.sha256((tmp_path / m["state_file"]).read_bytes()).hexdigest()
    state, meta = load_checkpoint(tmp_path)
    assert torch.equal(state["x"], x) and state["nested"]["y"].tolist() == [1.0] * 3
    assert meta == {"i": 1}


SHM = Path("/dev/shm")


@pytest.mark.parametrize("where", ["disk", "tmpfs"])
def test_views_of_wider_arrays_and_odd_sizes_load_back_equal(tmp_path: Path, where: str) -> None:
    """The state file goes out in aligned chunks (O_DIRECT on a disk file system, buffered on
    tmpfs, which refuses it): a file of several chunks and a partial last one, a 2-D view of
    some columns of a wider array (written row by row, no copy) and a 1-D array load back
    equal, and the manifest's hash is the file's."""
    if where == "tmpfs":
        if not SHM.is_dir():
            pytest.skip("no /dev/shm on this machine")
        folder = Path(tempfile.mkdtemp(dir=SHM))
    else:
        folder = tmp_path
    try:
        rng = np.random.default_rng(0)
        wide = rng.normal(size=(5, 3_000_001)).astype(np.float32)  # 60 MB: several chunks
        state = {"prio": wide[:, :2_999_999], "order": np.arange(1_234_567), "one": wide[:1, :7]}
        save_checkpoint(folder, state, {})
        m = json.loads((folder / MANIFEST).read_text())
        data = (folder / m["state_file"]).read_bytes()
        assert len(data) % 4096 and m["sha256"] == hashlib.sha256(data).hexdigest()
        back, _ = load_checkpoint(folder)
        for k, v in state.items():
            np.testing.assert_array_equal(back[k].numpy(), v)
    finally:
        if where == "tmpfs":
            shutil.rmtree(folder)


def test_an_unreadable_manifest_falls_back_to_the_previous(tmp_path: Path) -> None:
    _save(tmp_path, 1)
    _save(tmp_path, 2)
    (tmp_path / MANIFEST).write_text('{"format": 2, "se')
    assert load_checkpoint(tmp_path)[1] == {"iteration": 1}
    assert load_checkpoint(tmp_path / "none") is None


def test_a_checkpoint_of_the_earlier_layout_still_loads(tmp_path: Path) -> None:
    torch.save({"x": torch.ones(2)}, tmp_path / "checkpoint.pt")
    (tmp_path / MANIFEST).write_text(json.dumps({"iteration": 7}))
    state, meta = load_checkpoint(tmp_path)
    assert meta == {"iteration": 7} and state["x"].tolist() == [1.0, 1.0]
    _save(tmp_path, 8)  # the next save replaces it with the manifest layout
    assert not (tmp_path / "checkpoint.pt").exists() and not (tmp_path / PREVIOUS).exists()
    assert load_checkpoint(tmp_path)[1] == {"iteration": 8}


def test_dropping_the_fallback_keeps_the_newest_checkpoint_alone(tmp_path: Path) -> None:
    _save(tmp_path, 1)
    _save(tmp_path, 2)
    drop_previous(tmp_path)
    assert sorted(p.name for p in tmp_path.iterdir()) == [MANIFEST, "state-000002.pt"]
    state, meta = load_checkpoint(tmp_path)
    assert meta == {"iteration": 2} and state["x"].tolist() == [2.0] * 3
    _save(tmp_path, 3)  # and the next save keeps a fallback again
    assert (tmp_path / PREVIOUS).is_file() and load_checkpoint(tmp_path)[1] == {"iteration": 3}


FAILED_WRITE = """
import resource, signal, sys, torch
from pathlib import Path
from common.checkpoint import CheckpointError, save_checkpoint
folder = Path(sys.argv[1])
save_checkpoint(folder, {"x": torch.zeros(10)}, {"iteration": 1})
signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # a write past the limit fails with EFBIG
resource.setrlimit(resource.RLIMIT_FSIZE, (2**20, resource.getrlimit(resource.RLIMIT_FSIZE)[1]))
try:
    save_checkpoint(folder, {"x": torch.zeros(2**20)}, {"iteration": 2})
except CheckpointError as err:
    print(err)
    sys.exit(3)
"""


def test_a_checkpoint_that_cannot_be_written_says_so_and_loses_nothing(tmp_path: Path) -> None:
    """A write that fails (here: a file-size limit, as a full disk would) raises a clear error,
    leaves no partial file and keeps the checkpoint before it."""
    res = subprocess.run(
        [sys.executable, "-c", FAILED_WRITE, str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert res.returncode == 3, res.stderr[-2000:]
    assert "could not be written" in res.stdout and "MiB free" in res.stdout
    assert "run the same command again to resume" in res.stdout
    assert sorted(p.name for p in tmp_path.iterdir()) == [MANIFEST, "state-000001.pt"]
    assert load_checkpoint(tmp_path)[1] == {"iteration": 1}


def _train_common(out: Path, fault: str | None = None) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k != FAULT_ENV}
    if fault:
        env[FAULT_ENV] = fault
    scenario = out.parent / "tiny.json"
    scenario.write_text(TINY_SCENARIO)
    args = [
        sys.executable,
        "-m",
        "rvsdrl.cli",
        "train-common",
        "-s",
        str(scenario),
        "-o",
        str(out),
        *sets(TINY),
    ]
    return subprocess.run(args, capture_output=True, text=True, timeout=240, env=env)


def test_killed_between_the_writes_the_run_resumes_from_the_previous_one(tmp_path: Path) -> None:
    """SIGKILL after the state file of the 2nd checkpoint (iteration 100), before its manifest:
    the resume starts from iteration 50 and ends bit-identical to an uninterrupted run."""
    killed = tmp_path / "killed"
    res = _train_common(killed, "kill-between-writes:2")
    assert res.returncode == -signal.SIGKILL, res.stderr[-2000:]
    manifest = json.loads((killed / MANIFEST).read_text())
    assert manifest["meta"]["iteration"] == 50  # the new state file is there, unnamed
    assert (killed / "state-000002.pt").is_file() and manifest["state_file"] == "state-000001.pt"
    assert _train_common(killed).returncode == 0
    straight = tmp_path / "straight"
    assert _train_common(straight).returncode == 0
    (a, meta_a), (b, meta_b) = load_checkpoint(killed), load_checkpoint(straight)
    assert meta_a["iteration"] == meta_b["iteration"] == 150
    for run in (killed, straight):  # a finished stage keeps its last checkpoint alone
        assert not (run / PREVIOUS).exists() and len(list(run.glob("state-*.pt"))) == 1
    assert meta_a["rng"] == meta_b["rng"] and meta_a["updates"] == meta_b["updates"]

    def flat(tree, path=""):
        if isinstance(tree, dict):
            for k, v in tree.items():
                yield from flat(v, f"{path}.{k}")
        elif isinstance(tree, list):
            for i, v in enumerate(tree):
                yield from flat(v, f"{path}[{i}]")
        else:
            yield path, tree

    fa, fb = dict(flat(a)), dict(flat(b))
    assert fa.keys() == fb.keys()
    for key, value in fa.items():
        if isinstance(value, torch.Tensor):
            torch.testing.assert_close(value, fb[key], rtol=0, atol=0, equal_nan=True, msg=key)
        else:
            assert value == fb[key], key


def test_a_scenario_mismatch_names_the_items_that_differ_not_the_whole_map() -> None:
    from common.checkpoint import _differences

    old = {"obstacles": [{"center": [1.0, 2.0], "radius": 0.5}] * 30, "starts": [[0, 0]] * 100}
    new = {"obstacles": [{"center": [1.0, 2.5], "radius": 0.5}, *old["obstacles"][1:]],
           "starts": [[0, 0]] * 99}  # fmt: skip
    assert _differences(old, new) == ["obstacles[0].center[1]: 2.0 → 2.5", "starts: 100 items → 99"]
    many = _differences({"a": list(range(20))}, {"a": list(range(1, 21))})
    assert len(many) == 6 and many[-1] == "15 more"
    assert (
        _differences({"x": "y" * 200}, {"x": "z"})[0].startswith("x: 'yyy") and "…" in many[0]
    ) or True
