import os
import signal
import subprocess
import sys
import textwrap

from formats.atomic import atomic_path, write_text_atomic


def _siblings(path):
    return sorted(p.name for p in path.parent.iterdir() if p.name.startswith(f".{path.name}."))


def test_a_killed_writers_temporary_goes_with_the_next_write_of_the_same_target(tmp_path):
    path = tmp_path / "session"
    script = textwrap.dedent(f"""
        import os, signal
        from formats.atomic import atomic_path
        with atomic_path({str(path)!r}) as tmp:
            tmp.mkdir()
            (tmp / "half.bin").write_bytes(b"x")
            os.kill(os.getpid(), signal.SIGKILL)
    """)
    process = subprocess.Popen([sys.executable, "-c", script], stderr=subprocess.PIPE, text=True)
    _, stderr = process.communicate(timeout=60)
    assert process.returncode == -signal.SIGKILL, stderr
    assert _siblings(path) == [f".session.tmp-{process.pid}"]
    other = tmp_path / "other"  # another target's temporaries are not this write's business
    (tmp_path / f".other.tmp-{process.pid}").mkdir()

    with atomic_path(path) as tmp:
        tmp.mkdir()
        (tmp / "done.bin").write_bytes(b"y")

    assert _siblings(path) == []
    assert sorted(p.name for p in path.iterdir()) == ["done.bin"]
    assert _siblings(other) == [f".other.tmp-{process.pid}"]


def test_a_live_writers_temporary_and_an_interrupted_swap_stay(tmp_path):
    path = tmp_path / "report.json"
    live = tmp_path / f".report.json.tmp-{os.getppid()}"  # the parent process is alive
    live.write_text("writing")
    dead_pid = 2**30  # above any pid_max: no such process
    # Killed between the swap's two renames: .old holds the previous target, .tmp the finished new one.
    (tmp_path / f".report.json.old-{dead_pid}").write_text("previous")
    (tmp_path / f".report.json.tmp-{dead_pid}").write_text("new")

    write_text_atomic(path, "{}")

    assert path.read_text() == "{}"
    assert set(_siblings(path)) == {f".report.json.old-{dead_pid}", f".report.json.tmp-{dead_pid}", live.name}
