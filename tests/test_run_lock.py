"""The benchmark scripts' run-folder lock: two processes must not train (and checkpoint) the same run at once."""

import subprocess
import sys
import time
from pathlib import Path

BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"
LOCK = "import sys; sys.path.insert(0, {bench!r}); from _results import lock_run_dir; lock_run_dir({run!r}); {then}"


def _locker(run_dir: Path, then: str) -> list[str]:
    return [sys.executable, "-c", LOCK.format(bench=str(BENCHMARKS), run=str(run_dir), then=then)]


def test_a_second_process_on_a_locked_run_folder_exits_75_naming_the_holder(tmp_path: Path) -> None:
    sys.path.insert(0, str(BENCHMARKS))
    from _results import RUN_LOCKED_EXIT

    holder = subprocess.Popen(
        _locker(tmp_path, "print('held', flush=True); import time; time.sleep(30)"), stdout=subprocess.PIPE
    )
    try:
        assert holder.stdout is not None and holder.stdout.readline().strip() == b"held"
        second = subprocess.run(_locker(tmp_path, "print('got it')"), capture_output=True, text=True, timeout=60)
        assert second.returncode == RUN_LOCKED_EXIT
        assert "got it" not in second.stdout
        assert f"pid {holder.pid}" in second.stderr
    finally:
        holder.kill()
        holder.wait()
    time.sleep(0.1)
    # the system releases the lock with its holder, also a killed one
    third = subprocess.run(_locker(tmp_path, "print('got it')"), capture_output=True, text=True, timeout=60)
    assert third.returncode == 0 and third.stdout.strip() == "got it"
