"""The launchers' child processes: waiting for a ready line, explaining a slow start."""
import sys

import pytest

from controller.launch import Child, LaunchError


def _child(code: str) -> Child:
    return Child("slow-tool", [sys.executable, "-c", code], prog="pytest")


def test_a_late_ready_line_is_explained_once_and_still_waited_for(capfd):
    # a planner's first start compiles its kernels for longer than any other start
    c = _child("import sys, time; time.sleep(1.5); print('ready now', file=sys.stderr, flush=True);"
               " time.sleep(30)")
    try:
        line = c.wait_line(lambda s: "ready" in s, 20.0, note=(0.3, "still compiling"))
    finally:
        c.stop(grace=1.0)
    assert line == "ready now"
    assert capfd.readouterr().err.count("pytest: note: still compiling") == 1


def test_a_prompt_ready_line_says_no_note(capfd):
    c = _child("import sys, time; print('ready now', file=sys.stderr, flush=True); time.sleep(30)")
    try:
        c.wait_line(lambda s: "ready" in s, 20.0, note=(5.0, "still compiling"))
    finally:
        c.stop(grace=1.0)
    assert "still compiling" not in capfd.readouterr().err


@pytest.mark.parametrize("code, words", [
    ("import sys; print('boom', file=sys.stderr); sys.exit(4)", "exited with status 4 before it was ready: boom"),
    ("import time; time.sleep(30)", "was not ready within 0.5 s"),
])
def test_no_ready_line_is_one_launch_error(code, words):
    c = _child(code)
    try:
        with pytest.raises(LaunchError, match=words):
            c.wait_line(lambda s: "ready" in s, 0.5 if "sleep" in code else 20.0)
    finally:
        c.stop(grace=1.0)
