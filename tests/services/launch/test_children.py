"""The launcher's stop of its children: SIGINT, SIGTERM, SIGKILL with grace periods; a wait
longer than a moment says what it waits for."""

from __future__ import annotations

import subprocess
import sys
import time

from tests.services.runtime.test_transport import wait_for
from wblc_hil.services.launch.children import NOTE_AFTER_S, Child, stop_children


def _child(tmp_path, name: str, code: str) -> Child:
    log = tmp_path / f"{name}.log"
    with open(log, "w") as out:
        p = subprocess.Popen([sys.executable, "-c", code], stdout=out, stderr=subprocess.STDOUT)
    wait_for(lambda: "up" in log.read_text() or p.poll() is not None, 30)
    assert "up" in log.read_text(), (p.poll(), log.read_text())
    return Child(name, p, log)


def test_a_child_slow_to_stop_is_waited_for_and_named_once(tmp_path):
    linger = NOTE_AFTER_S + 1.0
    code = (
        "import signal, time\n"
        f"signal.signal(signal.SIGINT, lambda *_: (time.sleep({linger}), exit(0)))\n"
        "print('up', flush=True)\n"
        "time.sleep(3600)\n"
    )
    c, said = _child(tmp_path, "rec", code), []
    t0 = time.monotonic()
    stop_children([c], (30.0, 3.0), said.append)
    assert c.proc.returncode == 0  # it finished in its grace: no SIGTERM, no SIGKILL
    assert linger - 0.5 < time.monotonic() - t0 < 30.0
    assert said == ["waiting up to 28 s more for rec to stop (SIGINT sent)"], said


def test_a_child_that_stops_at_once_says_nothing(tmp_path):
    c, said = (
        _child(tmp_path, "quick", "import time\nprint('up', flush=True)\ntime.sleep(3600)"),
        [],
    )
    stop_children([c], (30.0, 3.0), said.append)
    assert c.proc.returncode == -2 and said == []  # SIGINT's default: KeyboardInterrupt


def test_a_child_deaf_to_sigint_and_sigterm_is_killed(tmp_path):
    code = (
        "import signal, time\n"
        "for s in (signal.SIGINT, signal.SIGTERM):\n"
        "    signal.signal(s, signal.SIG_IGN)\n"
        "print('up', flush=True)\n"
        "time.sleep(3600)\n"
    )
    c, said = _child(tmp_path, "deaf", code), []
    stop_children([c], (0.2, 0.2), said.append)
    assert c.proc.returncode == -9 and said == []  # grace periods shorter than the note


def test_a_death_report_holds_every_threads_stack(tmp_path):
    code = (
        "import faulthandler, threading, time\n"
        "for i in range(300): print('line', i)\n"
        "def deep(n): return deep(n - 1) if n else time.sleep(3600)\n"
        "for _ in range(6): threading.Thread(target=deep, args=(8,), daemon=True).start()\n"
        "time.sleep(0.2)\n"
        "print('up', flush=True)\n"
        "faulthandler.dump_traceback(all_threads=True)\n"
    )
    c = _child(tmp_path, "stuck", code)
    c.proc.wait(30)
    lines = c.tail()
    assert len(lines) > 20 and "up" not in lines  # the whole dump, and nothing before it
    assert sum(" (most recent call first):" in ln for ln in lines) == 7, lines  # 6 + main
    assert sum("in deep" in ln for ln in lines) == 6 * 9, lines


def test_a_death_report_without_a_dump_is_the_logs_tail(tmp_path):
    c = _child(tmp_path, "plain", "for i in range(300): print('up', i)")
    c.proc.wait(30)
    assert c.tail() == [f"up {i}" for i in range(280, 300)]
