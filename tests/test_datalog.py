"""Crash-safe data: exclusive session folders, durable append-only rows, atomic session.json, the lock."""

import csv
import json
import os
import signal
import subprocess
import sys
import textwrap

import pytest

from wisar_common.errors import InputError
from study.datalog import SessionLock, create_session_dir
from wisar_common.formats.session import CsvLog, SessionFile, read_rows


def test_session_folder_is_created_exclusively(tmp_path):
    p = create_session_dir(tmp_path / "sessions", 7)
    assert p.name == "run-0007" and p.is_dir()
    with pytest.raises(InputError, match="--resume"):
        create_session_dir(tmp_path / "sessions", 7)


@pytest.mark.parametrize("mode", ["inline", "background"])
def test_rows_are_appended_with_header_and_quoting(tmp_path, mode):
    path = tmp_path / "e.csv"
    log = CsvLog(path, ("t_s", "event", "detail"), fsync=mode)
    log.write({"t_s": 0.1234567891, "event": "key", "detail": 'a, "quoted" text'})
    log.write({"t_s": 2.0, "event": "flip"})
    log.sync()
    log.close()
    log = CsvLog(path, ("t_s", "event", "detail"), fsync=mode)  # reopening appends
    log.write({"t_s": 3, "event": "x", "detail": None})
    log.close()
    with open(path, newline="") as fh:
        got = list(csv.reader(fh))
    assert got == [["t_s", "event", "detail"], ["0.123457", "key", 'a, "quoted" text'], ["2.0", "flip", ""],
                   ["3", "x", ""]]


def test_reopening_with_other_columns_is_refused(tmp_path):
    CsvLog(tmp_path / "r.csv", ("a", "b")).close()
    with pytest.raises(InputError, match="columns"):
        CsvLog(tmp_path / "r.csv", ("a", "c"))


def test_unknown_column_is_an_error(tmp_path):
    log = CsvLog(tmp_path / "r.csv", ("a",))
    with pytest.raises(KeyError):
        log.write({"b": 1})
    log.close()


def test_a_torn_last_row_is_skipped_by_the_reader_and_new_rows_start_on_a_new_line(tmp_path):
    path = tmp_path / "r.csv"
    path.write_text("a,b\n1,2\n3")  # what a power loss could leave
    log = CsvLog(path, ("a", "b"))
    log.write({"a": 5, "b": 6})
    log.close()
    assert read_rows(path) == [{"a": "1", "b": "2"}, {"a": "5", "b": "6"}]


WRITER = textwrap.dedent("""
    import sys
    from wisar_common.formats.session import CsvLog
    log = CsvLog(sys.argv[1], ("i", "payload"), fsync=sys.argv[2])
    i = 0
    while True:
        log.write({"i": i, "payload": "x" * (i % 300)})
        print(i, flush=True)
        i += 1
""")


@pytest.mark.parametrize("mode", ["inline", "background"])
def test_sigkill_loses_no_row_that_write_returned_for(tmp_path, mode):
    path = tmp_path / "k.csv"
    proc = subprocess.Popen([sys.executable, "-c", WRITER, str(path), mode], stdout=subprocess.PIPE, text=True)
    acknowledged = -1
    for line in proc.stdout:
        acknowledged = int(line)
        if acknowledged >= 300:
            break
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    with open(path, newline="") as fh:
        got = list(csv.reader(fh))[1:]
    assert len(got) >= acknowledged + 1
    assert [int(r[0]) for r in got] == list(range(len(got)))  # no gap, no torn row
    assert all(r[1] == "x" * (int(r[0]) % 300) for r in got)


def test_session_json_is_replaced_atomically(tmp_path):
    sf = SessionFile(tmp_path / "session.json", {"run": 3, "status": "running"})
    sf.save()
    sf.update(status="completed", progress={"phase": "thanks"})
    data = json.loads((tmp_path / "session.json").read_text())
    assert data == {"format": "wisar-session/1", "run": 3, "status": "completed", "progress": {"phase": "thanks"}}
    assert SessionFile.load(tmp_path / "session.json").data["status"] == "completed"
    assert [p.name for p in tmp_path.iterdir()] == ["session.json"]  # no temporary left behind


def test_lock_refuses_a_second_holder_and_is_freed_when_the_holder_dies(tmp_path):
    lock = SessionLock(tmp_path)
    with pytest.raises(InputError, match="in use by another running process"):
        SessionLock(tmp_path)
    lock.release()
    holder = subprocess.Popen([sys.executable, "-c", "import sys, time; from study.datalog import SessionLock; "
                               "l = SessionLock(sys.argv[1]); print('locked', flush=True); time.sleep(60)",
                               str(tmp_path)], stdout=subprocess.PIPE, text=True)
    assert holder.stdout.readline().strip() == "locked"
    with pytest.raises(InputError):
        SessionLock(tmp_path)
    os.kill(holder.pid, signal.SIGKILL)
    holder.wait()
    SessionLock(tmp_path).release()
