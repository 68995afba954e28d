"""Background readers for server-streaming calls: each stream's messages
land in a queue, so that one thread can wait on several streams."""

from __future__ import annotations

import queue
import threading

import grpc

_CLOSE = object()


class StreamReader:
    """Reads `responses` (a gRPC response iterator) on a daemon thread into a
    queue; `get()` returns the next message, or raises the stream's error."""

    def __init__(self, responses):
        self._responses = responses
        self._queue: queue.Queue = queue.Queue()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        try:
            for message in self._responses:
                self._queue.put(message)
            self._queue.put(StopIteration())
        except grpc.RpcError as e:  # the stream ended with a status
            self._queue.put(e)

    def get(self, timeout: float = 30.0):
        """The next message; StopIteration at the stream's OK end, the
        grpc.RpcError of a failed one, queue.Empty after `timeout` s."""
        item = self._queue.get(timeout=timeout)
        if isinstance(item, BaseException):
            # Leave the end in place for later calls.
            self._queue.put(item)
            raise item
        return item

    def cancel(self) -> None:
        """Cancels the call (its reader then ends)."""
        cancel = getattr(self._responses, "cancel", None)
        if cancel is not None:
            cancel()


class RequestQueue:
    """A request iterator for a client-streaming call, fed with `put()`."""

    def __init__(self):
        self._queue: queue.Queue = queue.Queue()

    def put(self, message) -> None:
        self._queue.put(message)

    def close(self) -> None:
        """Ends the request stream (the client's half-close)."""
        self._queue.put(_CLOSE)

    def __iter__(self):
        while True:
            item = self._queue.get()
            if item is _CLOSE:
                return
            yield item
