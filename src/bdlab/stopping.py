"""Stop requests: SIGINT and SIGTERM ask a long job to stop at a safe point.

A run (:meth:`bdlab.runner.Runner.run`) stops after its current generation,
checkpoint first; a local ablation (:func:`bdlab.ablation.run.run_ablation`)
starts no queued run and forwards SIGTERM to its running runs' kernels. Both
take their signals from one :class:`StopRequests`:

    >>> with StopRequests("stopping after this generation") as stop:
    ...     stop.signal is None  # no signal yet: go on
    True

The first SIGINT or SIGTERM only asks (the job looks at :attr:`signal` when it
can stop cleanly); a second SIGINT, for someone who cannot wait, raises
KeyboardInterrupt at once.
"""

from __future__ import annotations

import signal
import sys
import threading
from collections.abc import Callable
from types import FrameType, TracebackType

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)
"""The signals that ask to stop."""


class StopRequests:
    """While entered, SIGINT and SIGTERM ask to stop instead of ending the
    process.

    Each such signal prints ``bdlab: <SIGNAL>: <message>`` on stderr and
    calls ``on_request``; a SIGINT after an earlier request raises
    KeyboardInterrupt instead. The previous handlers are restored on leaving.
    Only the main thread can take signals: entered in another thread, it
    installs nothing and :attr:`signal` stays None.

    Args:
        message: what the job does now, printed after the signal's name
            (e.g. ``"stopping after this generation (checkpoint first)"``).
        on_request: called (in the main thread, inside the signal handler)
            after each request is printed, e.g. to pass the stop on to child
            processes; None: nothing more to do.
    """

    def __init__(
        self, message: str, on_request: Callable[[], None] | None = None
    ) -> None:
        self.message = message
        self.on_request = on_request
        self.signals: list[str] = []
        """The names of the signals that asked to stop, in order."""
        self._previous: dict[int, object] = {}

    @property
    def signal(self) -> str | None:
        """The name of the first signal that asked to stop (``"SIGINT"`` or
        ``"SIGTERM"``), or None while none did."""
        return self.signals[0] if self.signals else None

    def __enter__(self) -> StopRequests:
        if threading.current_thread() is threading.main_thread():
            for sig in STOP_SIGNALS:
                self._previous[sig] = signal.signal(sig, self._handle)
        return self

    def __exit__(
        self,
        kind: type[BaseException] | None,
        error: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)
        self._previous.clear()

    def _handle(self, signum: int, frame: FrameType | None) -> None:
        if self.signals and signum == signal.SIGINT:
            raise KeyboardInterrupt
        self.signals.append(signal.Signals(signum).name)
        print(
            f"\nbdlab: {self.signals[-1]}: {self.message}", file=sys.stderr, flush=True
        )
        if self.on_request is not None:
            self.on_request()
