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


def test_a_parents_stop_request_is_taken_once_at_a_safe_point():
    restore = interrupt.install(idle_ignores=True)
    try:
        with pytest.raises(KeyboardInterrupt), interrupt.simulating():
            os.kill(os.getpid(), interrupt.STOP_SIGNAL)  # marks, does not raise
            assert interrupt.stop_requested()
            interrupt.check()
        # The arm holds now: a second request (the group's Ctrl-C came as well) waits.
        with interrupt.simulating():
            os.kill(os.getpid(), interrupt.STOP_SIGNAL)
            interrupt.check()  # not taken again
        os.kill(os.getpid(), interrupt.STOP_SIGNAL)  # between episodes: ignored
    finally:
        restore()
        interrupt.install()()
        interrupt._stop_requested = False  # this test's process goes on
