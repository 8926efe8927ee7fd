"""Play a bag into a running `cityar record` and stop the recorder as a user does (Ctrl-C),
for the tests that compare what was recorded with what was sent."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path

CITYAR = [sys.executable, "-m", "cityar_tracker.cli"]


def play_while_recording(
    bag: Path,
    recorded: Path,
    record_topics: Sequence[str],
    play_args: Sequence[str],
    env: dict[str, str],
    timeout_s: float = 60.0,
) -> subprocess.CompletedProcess[str]:
    """`cityar play BAG *play_args` while `cityar record RECORDED --topics …` runs, then SIGINT
    to the recorder after a second's drain; the player's result (its return code checked by
    the caller). AssertionError when the recorder does not exit 0; it is always stopped."""
    recorder = subprocess.Popen(
        [*CITYAR, "record", str(recorded), "--topics", *record_topics],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        play = subprocess.run(
            [*CITYAR, "play", str(bag), *play_args],
            env=env,
            capture_output=True,
            text=True,
            timeout=timeout_s,
        )
        time.sleep(1.0)
        recorder.send_signal(signal.SIGINT)
        out, _ = recorder.communicate(timeout=15)
        assert recorder.returncode == 0, out
        return play
    finally:
        if recorder.poll() is None:
            recorder.kill()
            recorder.wait()
