"""The safe-point signal handler: a signal inside a simulation waits for the next
instant; one in its last instant is raised when it ends, never left behind."""

from __future__ import annotations

import os
import signal

import pytest

from jtservo.rcs import interrupt


def test_a_signal_during_a_simulation_waits_for_the_check():
    restore = interrupt.install()
    try:
        with pytest.raises(KeyboardInterrupt), interrupt.simulating():
            os.kill(os.getpid(), signal.SIGINT)  # marks, does not raise
            interrupt.check()
    finally:
        restore()
    interrupt.check()  # nothing left pending


def test_a_signal_in_the_last_instant_is_raised_when_the_simulation_ends():
    restore = interrupt.install()
    try:
        with pytest.raises(KeyboardInterrupt), interrupt.simulating():
            os.kill(os.getpid(), signal.SIGTERM)  # no check after it
    finally:
        restore()
    interrupt.check()


def test_outside_a_simulation_it_raises_at_once_and_restore_puts_the_handlers_back():
    before = signal.getsignal(signal.SIGTERM)
    restore = interrupt.install()
    try:
        with pytest.raises(KeyboardInterrupt):
            os.kill(os.getpid(), signal.SIGINT)
    finally:
        restore()
    assert signal.getsignal(signal.SIGTERM) is before


def test_a_worker_between_trials_ignores_it():
    restore = interrupt.install(idle_ignores=True)
    try:
        os.kill(os.getpid(), signal.SIGINT)  # ignored
    finally:
        restore()
        interrupt.install()()  # back to raising for the next users
