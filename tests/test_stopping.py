"""bdlab.stopping.StopRequests, with real signals sent to this process."""

from __future__ import annotations

import contextlib
import os
import signal
import threading
import time

import pytest

from bdlab.stopping import StopRequests


class ReachedOuterHandler(Exception):
    """A signal got past StopRequests to the handler installed before it."""


def _outer(signum, frame):
    raise ReachedOuterHandler(signal.Signals(signum).name)


@pytest.fixture(autouse=True)
def outer_handlers():
    """Handlers of our own for SIGINT and SIGTERM during each test: a signal
    that StopRequests lets through fails the test instead of ending pytest,
    and they are the handlers StopRequests must restore."""
    previous = {
        sig: signal.signal(sig, _outer) for sig in (signal.SIGINT, signal.SIGTERM)
    }
    yield
    for sig, handler in previous.items():
        signal.signal(sig, handler)


def _send(sig: signal.Signals, until=lambda: False) -> None:
    """Send ``sig`` to this process and wait (at most 5 s) until ``until()``
    holds or a handler raises."""
    os.kill(os.getpid(), sig)
    deadline = time.monotonic() + 5
    while not until() and time.monotonic() < deadline:
        time.sleep(0.001)


@pytest.mark.parametrize("first", [signal.SIGINT, signal.SIGTERM])
def test_the_first_signal_asks_to_stop_and_prints_one_line(first, capfd):
    calls = []
    with StopRequests("stopping now", on_request=lambda: calls.append(1)) as stop:
        assert stop.signal is None
        _send(first, until=lambda: stop.signal is not None)
        assert stop.signal == first.name
    assert calls == [1]
    assert capfd.readouterr().err == f"\nbdlab: {first.name}: stopping now\n"


@pytest.mark.parametrize("first", [signal.SIGINT, signal.SIGTERM])
def test_a_second_sigint_raises_keyboard_interrupt(first):
    with StopRequests("stopping") as stop:
        _send(first, until=lambda: stop.signal is not None)
        with pytest.raises(KeyboardInterrupt):
            _send(signal.SIGINT)
    assert stop.signal == first.name


def test_a_second_sigterm_asks_again_and_the_first_signal_is_kept(capfd):
    calls = []
    with StopRequests("stopping", on_request=lambda: calls.append(1)) as stop:
        _send(signal.SIGINT, until=lambda: len(stop.signals) == 1)
        _send(signal.SIGTERM, until=lambda: len(stop.signals) == 2)
    assert stop.signals == ["SIGINT", "SIGTERM"]
    assert stop.signal == "SIGINT"
    assert calls == [1, 1]
    assert capfd.readouterr().err.count("bdlab: ") == 2


@pytest.mark.parametrize("leave", ["normally", "by an exception"])
def test_the_previous_handlers_are_restored_on_leaving(leave):
    with (
        pytest.raises(RuntimeError) if leave != "normally" else contextlib.nullcontext()
    ):
        with StopRequests("stopping"):
            assert signal.getsignal(signal.SIGINT) is not _outer
            assert signal.getsignal(signal.SIGTERM) is not _outer
            if leave != "normally":
                raise RuntimeError("left")
    assert signal.getsignal(signal.SIGINT) is _outer
    assert signal.getsignal(signal.SIGTERM) is _outer
    with pytest.raises(ReachedOuterHandler, match="SIGTERM"):
        _send(signal.SIGTERM)


def test_nothing_is_installed_off_the_main_thread():
    seen = {}

    def inside():
        with StopRequests("stopping") as stop:
            seen["handlers"] = (
                signal.getsignal(signal.SIGINT),
                signal.getsignal(signal.SIGTERM),
            )
            seen["signal"] = stop.signal

    thread = threading.Thread(target=inside)
    thread.start()
    thread.join()
    assert seen == {"handlers": (_outer, _outer), "signal": None}
