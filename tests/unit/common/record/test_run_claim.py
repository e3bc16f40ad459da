"""Run folders are never shared or mixed (issue 14, defect 3) and a failed write leaves no
temp file (defect 4)."""

from __future__ import annotations

import errno
from multiprocessing.pool import ThreadPool
from pathlib import Path

import pytest

from zenoh_teleop.common.record.run_claim import (
    LOCK_NAME,
    RunFolderError,
    claim_run_dir,
    new_run_dir,
)
from zenoh_teleop.common.system.disk import write_text_atomic


def _new_dirs(root: str, n: int) -> list[str]:
    return [str(new_run_dir("x", Path(root))) for _ in range(n)]


def test_default_names_are_unique_even_within_one_millisecond(tmp_path: Path) -> None:
    names = _new_dirs(str(tmp_path), 50)
    assert len(set(names)) == 50
    assert all(Path(n).is_dir() and not any(Path(n).iterdir()) for n in names)


def test_concurrent_runs_get_distinct_default_folders(tmp_path: Path) -> None:
    with ThreadPool(4) as pool:
        results = pool.starmap(_new_dirs, [(str(tmp_path), 20)] * 4)
    names = [n for r in results for n in r]
    assert len(set(names)) == 80


def test_an_empty_or_new_folder_is_claimed_and_locked(tmp_path: Path) -> None:
    out = tmp_path / "a" / "b"
    with claim_run_dir(out):
        assert (out / LOCK_NAME).is_file()
        with pytest.raises(RunFolderError, match=r"in use by another run"):
            claim_run_dir(out, force=True)  # not even --force takes a running run's folder
    claim_run_dir(out).release()  # released: claimable again (only the lock file is in it)


def test_a_non_empty_folder_is_refused_without_force(tmp_path: Path) -> None:
    (tmp_path / "summary.json").write_text("{}")
    with pytest.raises(RunFolderError, match=r"not empty \(summary\.json\).*--force") as info:
        claim_run_dir(tmp_path)
    assert "\n" not in str(info.value)


def test_force_leaves_nothing_of_the_earlier_run(tmp_path: Path) -> None:
    (tmp_path / "summary.json").write_text("{}")
    (tmp_path / "telemetry").mkdir()
    (tmp_path / "telemetry" / "master.msgpack").write_bytes(b"old")
    with claim_run_dir(tmp_path, force=True):
        assert sorted(p.name for p in tmp_path.iterdir()) == [LOCK_NAME]


@pytest.mark.parametrize(
    ("make", "match"),
    [
        (lambda p: (p / "f").write_text("x") and p / "f", r"exists and is not a folder"),
        (lambda p: (p / "f").write_text("x") and p / "f" / "run", r"is a file, not a folder"),
    ],
)
def test_out_on_a_file_or_under_a_file_is_one_line(tmp_path: Path, make, match: str) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(RunFolderError, match=match):
        claim_run_dir(make(tmp_path))


def test_a_failed_atomic_write_leaves_no_temp_file(tmp_path: Path, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    def full(self: Path, _text: str) -> int:
        self.open("w").write("par")  # half written, then the disk is full
        raise OSError(errno.ENOSPC, "No space left on device", str(self))

    monkeypatch.setattr(Path, "write_text", full)
    with pytest.raises(OSError, match="No space"):
        write_text_atomic(tmp_path / "summary.json", "{}")
    monkeypatch.undo()
    assert list(tmp_path.iterdir()) == []
