"""No command hangs after an error or Ctrl-C: the process ends within seconds even while a compile runs.

Python handles a signal only in the main thread, between bytecodes, so Ctrl-C during a compile (XLA's
C++ holds the thread) used to wait for the compile, and a failed sweep's exit waited for its group threads.
"""

import os
import signal
import subprocess
import sys
import textwrap
import time

from tubedagger.cli import INTERRUPT_GRACE_SECONDS

SLACK_SECONDS = 3.0
"""What the process may take after the grace period to print and end (a loaded test machine)."""


def _python(code: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-c", textwrap.dedent(code)], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, start_new_session=True)


def test_a_failed_command_ends_while_another_thread_still_works():
    proc = _python("""
        import threading, time
        from tubedagger.cli import _exit
        threading.Thread(target=time.sleep, args=(600,)).start()  # a compile an error left behind
        print("ready", flush=True)
        _exit(2, teardown=True)
    """)
    assert proc.stdout.readline() == "ready\n"
    assert proc.wait(timeout=30) == 2


def test_ctrl_c_during_a_compile_in_the_main_thread_ends_the_command(tmp_path):
    """A tube build compiles its closed loop in the main thread: Ctrl-C there ends the process within the
    grace period, with the one interrupted line and no half-written tube."""
    out = tmp_path / "tube.npz"
    proc = subprocess.Popen([sys.executable, "-m", "tubedagger.cli", "tube", "compute", "--env", "inverted_pendulum",
                             "--out", str(out)], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            start_new_session=True, env={**os.environ, "TUBEDAGGER_COMPILATION_CACHE": "off"})
    lines = []
    for line in proc.stdout:
        lines.append(line)
        if "compiling" in line:
            break
    assert lines and "compiling" in lines[-1], "".join(lines)
    sent = time.monotonic()
    os.killpg(proc.pid, signal.SIGINT)
    rest = proc.stdout.read()
    code = proc.wait(timeout=120)
    elapsed = time.monotonic() - sent
    assert code == 130 and rest.count("tubedagger: interrupted") == 1, rest
    assert elapsed < INTERRUPT_GRACE_SECONDS + SLACK_SECONDS, f"ended {elapsed:.1f} s after Ctrl-C"
    assert not out.exists() and not [p for p in tmp_path.iterdir() if p.name.endswith(".tmp")]
