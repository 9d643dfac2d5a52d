"""The suite's watchdog (conftest.py): a test stuck where pytest-timeout's alarm cannot reach ends
its worker, the others go on, and the summary shows where it was stuck."""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow


def test_a_test_stuck_past_the_alarm_ends_its_worker_and_the_summary_shows_its_stack(tmp_path: Path) -> None:
    conftest = (Path(__file__).parent / "conftest.py").read_text()
    assert "WATCHDOG_MARGIN_S = 60\n" in conftest
    (tmp_path / "conftest.py").write_text(conftest.replace("WATCHDOG_MARGIN_S = 60\n", "WATCHDOG_MARGIN_S = 1\n"))
    (tmp_path / "pytest.ini").write_text("[pytest]\ntimeout = 1\n")
    (tmp_path / "test_stuck.py").write_text(textwrap.dedent("""
        import signal, time

        def test_fine():
            pass

        def test_stuck_where_no_alarm_reaches():
            signal.pthread_sigmask(signal.SIG_BLOCK, [signal.SIGALRM])  # as C code that never returns
            time.sleep(60)

        def test_fine_too():
            pass
    """))
    result = subprocess.run([sys.executable, "-m", "pytest", "-n", "2", "-p", "no:cacheprovider", str(tmp_path)],
                            cwd=tmp_path, capture_output=True, text=True, timeout=120)
    out = result.stdout
    assert result.returncode == 1, out + result.stderr
    assert "1 failed, 2 passed" in out
    assert "test_stuck.py::test_stuck_where_no_alarm_reaches ran past its 1 s timeout and 1 s more" in out
    assert 'test_stuck.py", line 9 in test_stuck_where_no_alarm_reaches' in out  # the stuck line, from the stack
