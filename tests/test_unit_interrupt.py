"""The stop signals by hand, in this process: the first SIGINT or SIGTERM only sets a flag (and
says what happens next), a second one stops at once, and the previous handlers come back."""

from __future__ import annotations

import os
import signal
import threading

import pytest

from pyfu_registry.train.interrupt import StopSignals, TrainingInterrupted


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_the_first_signal_sets_the_flag_and_the_second_stops_at_once(signum, capfd) -> None:
    before = {s: signal.getsignal(s) for s in StopSignals.SIGNALS}
    name = signal.Signals(signum).name
    with StopSignals("stage 'lidar'") as signals:
        assert signals.received is None
        assert all(signal.getsignal(s) == signals._handle for s in StopSignals.SIGNALS)
        os.kill(os.getpid(), signum)
        assert signals.received == name
        assert capfd.readouterr().err == (f"pyfu: {name}: stage 'lidar' finishes its current step, then writes a "
                                          "checkpoint (send it again to exit at once)\n")
        with pytest.raises(TrainingInterrupted, match=rf"^{name} again: stage 'lidar' stopped at once; "
                                                      "the last checkpoint stands$"):
            os.kill(os.getpid(), signum)
    assert {s: signal.getsignal(s) for s in StopSignals.SIGNALS} == before
    assert issubclass(TrainingInterrupted, KeyboardInterrupt)


def test_either_signal_counts_as_the_second() -> None:
    with StopSignals("the study") as signals:
        os.kill(os.getpid(), signal.SIGTERM)
        with pytest.raises(TrainingInterrupted, match="^SIGINT again"):
            os.kill(os.getpid(), signal.SIGINT)
    assert signals.received == "SIGTERM"


def test_off_the_main_thread_nothing_is_installed() -> None:
    before = signal.getsignal(signal.SIGTERM)
    seen = []

    def worker() -> None:
        with StopSignals("x") as signals:
            seen.append((signal.getsignal(signal.SIGTERM), dict(signals._previous)))

    thread = threading.Thread(target=worker)
    thread.start()
    thread.join()
    assert seen == [(before, {})]
